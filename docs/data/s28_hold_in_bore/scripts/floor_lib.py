"""Stop 28's first prototype (docs/held_out_clock.md section 18.2): hold the agent's lateral
axes while the slave's insertion axis is below the lowest height at which the demos moved
laterally (learned from the demos). Its driver passes bores=None, so that only this hold acts."""
import numpy as np
from teleprim.sharing import agents as A

STATE = {"floor": None, "iy": 1, "margin": 0.0}

def floor_from_demos(demos, iy=1, speed=20.0, q=0.0):
    ys = []
    for d in demos:
        V = np.gradient(d.X, d.t, axis=0)
        lat = np.delete(np.abs(V), iy, axis=1).max(axis=1)
        ys.append(d.X[lat > speed, iy])
    ys = np.concatenate(ys)
    return float(np.quantile(ys, q)) if ys.size else -np.inf

_orig_step = A._Agent.step

def step(self, position, dt):
    cmd = _orig_step(self, position, dt)
    f = STATE["floor"]
    if f is not None and not self.autonomous and np.isfinite(position).all() and position[STATE["iy"]] < f - STATE["margin"]:
        driven = self._all if self.autonomous else self.agent_mask
        lat = driven.copy(); lat[STATE["iy"]] = False
        self.x[lat] = position[lat]; self.v[lat] = 0.0; self._cmd[lat] = 0.0; cmd[lat] = 0.0
    return cmd

def install():
    A._Agent.step = step
    A.AgentSynchronized.compiled_cycles = lambda self, dt: None

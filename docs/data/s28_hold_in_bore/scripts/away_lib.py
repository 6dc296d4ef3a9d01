"""Stop 28's prototype of the merged hold, in Python (docs/held_out_clock.md section 18.2): in a
bore, a command away from its centre is held. Its driver passes bores=None, so that only this
hold acts."""
import numpy as np
from teleprim.sharing import agents as A
STATE = {"rig": None}
_orig = A._Agent.step
def step(self, position, dt):
    # main's motion (no kernel hold), then the away-from-centre hold
    cmd = _orig(self, position, dt)
    rig = STATE["rig"]
    if rig is None or self.autonomous or not np.isfinite(position).all():
        return cmd
    names = list(self.model.names); iy = names.index(rig.insert_axis)
    if not self._follow[iy] or not position[iy] < rig.plate_height:
        return cmd
    ip = [names.index(a) for a in rig.plane_axes]
    p = position[ip]; c = rig.holes[np.argmin(((rig.holes - p) ** 2).sum(1))]
    v = cmd[ip] * self.agent_mask[ip]
    if np.dot(p - c, v) > 0:
        lat = self.agent_mask.copy()
        self.x[lat] = position[lat]; self.v[lat] = 0.0; self._cmd[lat] = 0.0; cmd[lat] = 0.0
    return cmd
def install():
    A._Agent.step = step
    A.AgentSynchronized.compiled_cycles = lambda self, dt: None

"""Python-loop trace of the clock: every 20 ms: t, truth, estimate, output, target, gate cap, held, outside, y."""
import sys, pathlib
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[4] / 'bench'))
import numpy as np, json
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import clock as C, agents as A
A.AgentSynchronized.compiled_cycles = lambda self, dt: None
setting, seed, case, t0, t1 = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
log = []
orig = C.ClockEstimator.update
def upd(self, position, dt=None):
    out = orig(self, position, dt)
    log.append((self._time, self.filter.s if self.filter is not None else self.state.s, out, self._target if self._target is not None else np.nan,
                self.filter.state.cap if self.filter is not None else np.nan, self.state.held,
                self.is_outside(position), float(position[1])))
    return out
C.ClockEstimator.update = upd
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto)
print(r.metrics()['holes_inserted'], r.metrics()['collisions'])
k = 0
for (t, est, out, tgt, cap, held, outside, y) in log:
    if t0 <= t <= t1:
        k += 1
        if k % int(sys.argv[6] if len(sys.argv) > 6 else 20) == 0:
            tr = oracle.truth(np.array([t]))[0] / (2*np.pi)
            print(f"t {t:6.2f} true {tr:.3f} est {est/(2*np.pi):.3f} out {out/(2*np.pi):.3f} tgt {tgt/(2*np.pi):.3f} cap {cap:.3f} held {held:d} outside {outside:d} y {y:6.1f}")

"""per update: held, outside, est, out, truth, y, the model's y band at the true phase."""
import sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import clock as C
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
t0, t1 = float(sys.argv[4]), float(sys.argv[5])
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
log = []
orig = C.ClockEstimator._end_updates
def hook(self, state, position):
    out = orig(self, state, position)
    log.append((self._time, self.state.s/(2*np.pi), out/(2*np.pi), self.state.held, self.is_outside(position), np.asarray(position)[self.operator.dofs].copy(), int(state[5]), bool(state[4])))
    return out
C.ClockEstimator._end_updates = hook
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto)
print(r.metrics()['holes_inserted'], r.metrics()['collisions'])
for (t, est, out, held, outside, x, due, halted) in log:
    if t0 <= t <= t1:
        tr = oracle.truth(np.array([t]))[0] / (2*np.pi)
        print(f"t {t:5.2f} true {tr:.3f} est {est:.3f} out {out:.3f} held {held:d} outside {outside:d} due {due} halted {halted:d} x {x}")

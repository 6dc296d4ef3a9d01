"""Python-loop trace (docs/data/s29_fast_hover/scripts/tr.py; its "r" column here is the gate's floor):
t, truth, estimate, clock, lead target, gate cap, slave x,y,z, force. usage: tr2.py SETTING SEED CASE T0 T1 EVERY [OPTIONS_JSON]"""
import sys, json
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
import numpy as np
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import clock as C, agents as A
A.AgentSynchronized.compiled_cycles = lambda self, dt: None
setting, seed, case, t0, t1, every = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
opts = json.loads(sys.argv[7]) if len(sys.argv) > 7 else {}
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
if opts.pop("oracle", False):
    opts["clock"] = oracle
log = []
orig = C.ClockEstimator.update
def upd(self, position, dt=None):
    out = orig(self, position, dt)
    log.append((self._time, self.filter.s if self.filter is not None else self.state.s, out,
                self._target if self._target is not None else np.nan, self.filter.state.cap if self.filter is not None else np.nan, self.filter.state.estimate, self.filter.state.gate.passed[2]))
    return out
C.ClockEstimator.update = upd
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options=opts)
print(r.metrics()['holes_inserted'], r.metrics()['collisions'], "holes", np.asarray(ds.rig.holes).tolist())
T = np.array([l[0] for l in log])
for k, (t, est, out, tgt, cap, pe, pp) in enumerate(log):
    if t0 <= t <= t1 and k % every == 0:
        i = min(int(round(t / 1e-3)), r.t.size - 1)
        tr = oracle.truth(np.array([t]))[0] / (2*np.pi)
        x = r.X[i]
        print(f"t {t:6.2f} true {tr:.3f} est {est/(2*np.pi):.3f} out {out/(2*np.pi):.3f} tgt {tgt/(2*np.pi):.3f} cap {cap:.3f} post {pe:.3f} r {pp:4.1f} "
              f"x {x[0]:7.1f} y {x[1]:6.1f} z {x[2]:7.1f} vax {r.v_agent[i,0]:7.1f} f {r.force[i]:5.1f}")
if not log:
    for i in range(0, r.t.size, every * 10):
        t = r.t[i]
        if t0 <= t <= t1:
            tr = oracle.truth(np.array([t]))[0] / (2*np.pi)
            x = r.X[i]
            print(f"t {t:6.2f} true {tr:.3f} s {r.s[i]/(2*np.pi):.3f} x {x[0]:7.1f} y {x[1]:6.1f} z {x[2]:7.1f} vax {r.v_agent[i,0]:7.1f} f {r.force[i]:5.1f}")

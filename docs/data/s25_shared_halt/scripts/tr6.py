"""per 20 ms: agent DMP state vs slave on every axis, command, halted, clock."""
import sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import agents as A
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
t0, t1 = float(sys.argv[4]), float(sys.argv[5])
opts = eval(sys.argv[6]) if len(sys.argv) > 6 else {}
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
log = []
orig = A._Agent._after_motion
T = [0.0]
def hook(self, position, dt, driven, lead_max):
    T[0] += dt
    orig(self, position, dt, driven, lead_max)
    log.append((T[0], self.s/(2*np.pi), self.halted, lead_max, self.x.copy(), position.copy(), self._cmd.copy()))
A._Agent._after_motion = hook
A.AgentSynchronized.compiled_cycles = lambda self, dt: None
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options=opts)
m = r.metrics(); print(len(log), m['holes_inserted'], m['collisions'], model.names)
for (t, s, h, lm, x, p, c) in log[::10]:
    if t0 <= t <= t1:
        tr = oracle.truth(np.array([t]))[0] / (2*np.pi)
        print(f"t {t:5.2f} true {tr:.3f} clock {s:.3f} halt {h:d} err {lm:5.1f} x " + " ".join(f"{v:6.1f}" for v in x) + " slave " + " ".join(f"{v:6.1f}" for v in p) + " cmd " + " ".join(f"{v:6.0f}" for v in c))

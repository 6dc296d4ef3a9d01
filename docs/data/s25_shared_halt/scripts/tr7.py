import sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import agents as A
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
opts = eval(sys.argv[4]) if len(sys.argv) > 4 else {}
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
log = []
orig = A._Agent._after_motion
T = [0.0]
def hook(self, position, dt, driven, lead_max):
    T[0] += dt
    orig(self, position, dt, driven, lead_max)
    log.append((T[0], self.s/(2*np.pi), self.halted, self.autonomous, lead_max, self.x.copy(), position.copy(), self._cmd.copy()))
A._Agent._after_motion = hook
A.AgentSynchronized.compiled_cycles = lambda self, dt: None
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options=opts)
m = r.metrics(); print(m['holes_inserted'], m['collisions'], 'T', r.t[-1])
a = np.array([l[3] for l in log]); h = np.array([l[2] for l in log])
sw = int(np.flatnonzero(a)[0]); print('switch', log[sw][0], 'halted cycles in autonomy', int((h & a).sum()))
idx = np.flatnonzero(h & a)
if idx.size:
    # runs of halts
    br = np.flatnonzero(np.diff(idx) > 1)
    starts = np.r_[idx[0], idx[br + 1]]; ends = np.r_[idx[br], idx[-1]]
    for s0, e0 in zip(starts, ends):
        t, s, *_ = log[s0]
        print(f"halt {log[s0][0]:.3f}-{log[e0][0]:.3f} clock {log[s0][1]:.3f}->{log[e0][1]:.3f} err {log[s0][4]:.1f} x {np.round(log[s0][5],1)} slave {np.round(log[s0][6],1)}")
for i in range(sw - 20, sw + 3000, 100):
    t, s, hh, au, lm, x, p, c = log[i]
    print(f"t {t:6.3f} clock {s:.3f} halt {hh:d} auto {au:d} err {lm:5.1f} x {np.round(x,1)} slave {np.round(p,1)} cmd {np.round(c)}")

import sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import sharing_quality as Q
from teleprim.sim.session import run_session
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
step = int(sys.argv[4]) if len(sys.argv) > 4 else 100
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
opts = {}
if len(sys.argv) > 5 and sys.argv[5] == 'oracle': opts = {"clock": oracle}
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options=opts)
m = r.metrics(); print(m['holes_inserted'], m['collisions'], m['success'], 'learned dur', model.phase.duration, 'op dur', (op.t[-1]-op.t[0])/sp)
truth = oracle.truth(r.t) / (2*np.pi)
hit = np.flatnonzero(r.force > 0)
i0 = int(hit[0]) if hit.size else len(r.t)
# the band along the model's progress at the clock and at the truth
ph = model.phase
D = model.n_dofs
def band(u):
    s = ph.from_progress(np.asarray(u) % 1.0)
    X = np.broadcast_to(np.asarray(s, float).reshape(1, -1, 1), (D, np.size(u), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(X))[..., 0]
idx = np.arange(0, min(len(r.t), i0 + 300), step)
bc = band(r.s[idx] / (2*np.pi)); bt = band(truth[idx])
for k, i in enumerate(idx):
    print(f"t {r.t[i]:6.2f} true {truth[i]:.3f} clock {r.s[i]/(2*np.pi):.3f} err {r.s[i]/(2*np.pi)-truth[i]:+.3f} X " + " ".join(f"{v:6.1f}" for v in r.X[i]) +
          " | band@clock " + " ".join(f"{v:6.1f}" for v in bc[:, k]) + " | band@true " + " ".join(f"{v:6.1f}" for v in bt[:, k]) + f" F {r.force[i]:.1f}")

import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[4] / 'bench'))
import sharing_quality as Q, numpy as np, json
from teleprim.sim.session import run_session
from teleprim.sim.operators import ReplayOperator
setting, seed, case, t0, t1 = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
opt = json.loads(sys.argv[6]) if len(sys.argv) > 6 else {}
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
r = run_session(model, "agent-sync", ds.rig, operator, axes, autonomous_after=auto, agent_options=opt)
m = r.metrics(); print(m['holes_inserted'], m['collisions'])
tr = oracle.truth(r.t) / (2*np.pi)
for i in range(0, r.t.size, 10):
    if t0 <= r.t[i] <= t1:
        print(f"t {r.t[i]:5.2f} true {tr[i]:.3f} clk {r.s[i]/(2*np.pi):.3f} X {np.array2string(r.X[i], precision=1)} va {np.array2string(r.v_agent[i], precision=0)} vo {np.array2string(r.v_operator[i], precision=0)} f {r.force[i]:.1f}")

"""trace a case: every 20 ms: t, truth u, clock u, slave x,y,z, v_agent, v_op, force"""
import sys, numpy as np
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[4] / 'bench'))
import sharing_quality as Q
from teleprim.sim.session import run_session
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
t0, t1 = float(sys.argv[4]), float(sys.argv[5])
clock = sys.argv[6] if len(sys.argv) > 6 else "estimator"
ds, model, op, prog = Q.make_case_data(setting, seed)
import os
if os.environ.get('FLOOR'):
    sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent)); import floor_lib as F; F.install(); F.STATE['floor'] = F.floor_from_demos(ds.demos[:4]); print('floor', F.STATE['floor'])
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
opts = {"clock": oracle} if clock == "oracle" else {}
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options=opts)
m = r.metrics()
print('switch', r.t[np.argmax(r.autonomous)] if r.autonomous.any() else None, 'contacts', r.t[np.flatnonzero(np.diff((r.force>0).astype(int))==1)+1][:8]); print(m['holes_inserted'], m['collisions'], m['missed_holes'], 'holes', ds.rig.holes.tolist(), 'dur', op.t[-1]/sp, 'learned', model.phase.duration)
tr = oracle.truth(r.t) / (2*np.pi)
for i in range(0, r.t.size, 20):
    t = r.t[i]
    if t0 <= t <= t1:
        print(f"t {t:5.2f} true {tr[i]:.3f} clk {r.s[i]/(2*np.pi):.3f} X {np.array2string(r.X[i], precision=1)} va {np.array2string(r.v_agent[i], precision=0)} vo {np.array2string(r.v_operator[i], precision=0)} f {r.force[i]:.1f}")

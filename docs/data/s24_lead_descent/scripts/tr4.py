import sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import sharing_quality as Q
from teleprim.sim.session import run_session
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
opts = {} if len(sys.argv) < 5 else {"lead_descent": None}
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options=opts)
m = r.metrics(); print(m['holes_inserted'], m['collisions'], m.get('missed_holes'), 'T', r.t[-1])
truth = oracle.truth(r.t) / (2*np.pi)
sw = int(np.flatnonzero(r.autonomous)[0])
print('switch at', r.t[sw], 'clock', r.s[sw]/(2*np.pi), 'truth', truth[sw])
for i in list(range(sw-600, sw+4000, 200)):
    print(f"t {r.t[i]:6.2f} {'A' if r.autonomous[i] else 'S'} true {truth[i]:.3f} clock {r.s[i]/(2*np.pi):.3f} X " + " ".join(f"{v:6.1f}" for v in r.X[i]) + f" F {r.force[i]:.1f}")

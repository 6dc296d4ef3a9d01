import sys
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[4] / 'bench'))
import numpy as np
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import agents as A, phase_filter as P
A.AgentSynchronized.compiled_cycles = lambda self, dt: None
setting, seed, case, t0, t1, every = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
orig = P.PhaseFilter.update
T = [0.0]; k = [0]
def upd(self, position, outside=False, velocity=None):
    orig(self, position, outside, velocity)
    T[0] += self.period
    st = self.state
    if t0 <= T[0] <= t1:
        k[0] += 1
        if k[0] % every == 0:
            b = st.belief
            marg = b.sum(axis=1) if b.ndim == 2 else b
            top = np.argsort(marg)[-3:][::-1]
            tr = oracle.truth(np.array([T[0]]))[0] / (2*np.pi)
            print(f"t {T[0]:6.2f} true {tr:.3f} u {st.u:.3f} est {st.estimate:.3f} pace {st.pace:.2f} rate {st.rate:.4f} held {st.held:d} cap {st.cap:.3f} y {position[1]:6.1f} v {np.array2string(st.velocity, precision=1)} top {top} {np.array2string(marg[top], precision=3)}")
P.PhaseFilter.update = upd
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto)
print(r.metrics()['holes_inserted'])

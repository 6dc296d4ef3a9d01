import sys, json
import numpy as np
import teleprim.sharing.phase_filter as pf
from teleprim.evaluation.study import learn_dataset, draw_subject, trial_seed, MODES
from teleprim.data.synth import synth_rig
from teleprim.sim.operators import ReactiveOperator
from teleprim.sim.session import run_session
gen, sseed, k, j = (int(a) for a in sys.argv[1:5])
settings = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
t0, t1 = float(sys.argv[6]), float(sys.argv[7])
model, info = learn_dataset(gen)
rig = synth_rig()
log = []
orig_update = pf.PhaseFilter.update
def upd(self, position, outside=False, velocity=None):
    orig_update(self, position, outside, velocity)
    st = self.state
    pu = st.belief.sum(1)
    log.append((self._time, st.u, st.estimate, st.pace, st.cap, pu.copy(), np.asarray(position)[self.dofs].copy(),
                None if self.velocity is None else self.velocity.copy(), outside))
pf.PhaseFilter.update = upd
sub = draw_subject(sseed, k); ts = trial_seed(sseed, k, j)
op = ReactiveOperator(rig, model.names, sub)
res = run_session(model, "agent-sync", rig, op, ("y",), seed=ts,
                  agent_options=MODES["agent-sync"].agent_options(clock="filter", clock_settings=settings))
print("missed", res.events.missed_holes)
G = log[0][5].size
grid = (np.arange(G) + 0.5) / G
uu = res.s / (2 * np.pi)
for (t, u, est, pace, cap, pu, x, v, out) in log:
    if not (t0 <= t <= t1): continue
    i = min(np.searchsorted(res.t, t), res.t.size - 1)
    top = np.argsort(pu)[::-1][:3]
    print(f"t {t:6.3f} agent {uu[i]:.3f} u {u:.3f} est {est:.3f} pace {pace:.2f} cap {cap:.3f} y {x[0]:5.1f} vy {(v[0] if v is not None else np.nan):6.1f} out {int(out)} top " +
          " ".join(f"{grid[q]:.3f}:{pu[q]:.2f}" for q in top))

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
first = [True]
def upd(self, position, outside=False, velocity=None):
    orig_update(self, position, outside, velocity)
    st = self.state
    if first[0]:
        first[0] = False
        g = self.gate
        print("gated", [np.round(p, 3) for p, s in g.gated], "conf", [np.round(c, 3) for c in g.confirmed], "band", g.band, "floor", g.floor)
    gs = st.gate
    if t0 <= self._time <= t1:
        z = gs.seen[0]
        print(f"t {self._time:6.3f} u {st.u:.3f} est {st.estimate:.3f} cap {st.cap:.3f} turns {z.turns} taken {gs.taken} owed {gs.owed} owed_at {np.round(gs.owed_at,3)} passed {gs.passed_u:.3f} ext {z.ext:.1f} start {z.start:.1f} y {position[1]:.1f}")
pf.PhaseFilter.update = upd
sub = draw_subject(sseed, k); ts = trial_seed(sseed, k, j)
op = ReactiveOperator(rig, model.names, sub)
res = run_session(model, "agent-sync", rig, op, ("y",), seed=ts,
                  agent_options=MODES["agent-sync"].agent_options(clock="filter", clock_settings=settings))
print("missed", res.events.missed_holes)

"""Record the default clock's filter-step calls of the bench session (seed 0, y, 20 s)."""
import pickle, numpy as np
import teleprim.sharing.phase_filter as pf
from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session
calls = []
TT = []
orig = pf.phase_filter_step
def rec(b, t, terms, x, v, uv, ue, out):
    orig(b, t, terms, x, v, uv, ue, out)
    TT.append((t, terms)) if not TT else None
    calls.append((b.copy(), x.copy(), v.copy(), uv, ue, out.copy()))
pf.phase_filter_step = rec
ds = synthesize(5, seed=0)
model = learn(ds.demos[:4], kind="rhythmic")
op = ds.demos[4]
duration = op.t[-1] - op.t[0]
r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, duration/20), ("y",))
# tables and terms of the filter
t, terms = TT[0]
pickle.dump(dict(calls=calls, tables=t, terms=terms), open("calls.pkl", "wb"))
print(len(calls), t[15:21], [a.shape for a in terms], set((c[3], c[4]) for c in calls))

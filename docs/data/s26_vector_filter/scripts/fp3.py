import numpy as np, time, sys
from numba import njit
from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.learning.reproduce import ForcingField
from teleprim.numerics.compiled import forcing_point, gmr_point
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session
ds = synthesize(5, seed=0)
model = learn(ds.demos[:4], kind="rhythmic")
op = ds.demos[4]; duration = op.t[-1] - op.t[0]
r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, duration / 20), ("y",))
args = ForcingField(model).args
X = np.ascontiguousarray(r.X, float); S = np.ascontiguousarray(r.s, float)
@njit
def loop(X, ss, t, out, rows):
    acc = 0.0
    for i in range(ss.shape[0]):
        forcing_point(X[i], ss[i], t, out, rows)
        acc += out[0] + out[1] + out[2]
    return acc
out = np.empty(3)
res = {}
for rows in ([True, False, True], [True, True, True]):
    rr = np.array(rows); loop(X, S, args, out, rr)
    best = 1e9
    for _ in range(5):
        c0 = time.process_time(); a = loop(X, S, args, out, rr); best = min(best, time.process_time() - c0)
    print(rows, round(best / S.size * 1e6, 3), "us per call", a)

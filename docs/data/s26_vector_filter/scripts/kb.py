# Run from a tree's src on PYTHONPATH; calls.pkl is record.py's output. Works on main before
# stop 26 too (its stages take no work space).
import pickle, time, numpy as np, sys
from teleprim.numerics.compiled import phase_filter_step
d = pickle.load(open('calls.pkl', 'rb'))
t, terms, calls = d['tables'], d['terms'], d['calls']
G, R = calls[0][0].shape
out = np.empty((G, R)); import teleprim.numerics.compiled as C; work = C.filter_work(G, R) if hasattr(C, 'filter_work') else None
W = () if work is None else (work,)
worst = 0
for b, x, v, uv, ue, ref in calls:
    phase_filter_step(b, t, terms, x, v, uv, ue, out, *W)
    worst = max(worst, np.max(np.abs(out - ref) / np.maximum(ref, 1e-300) * (ref > 1e-250)))
print("worst rel diff", worst)
best = 1e9
for rep in range(5):
    c0 = time.process_time()
    for b, x, v, uv, ue, ref in calls:
        phase_filter_step(b, t, terms, x, v, uv, ue, out, *W)
    best = min(best, (time.process_time() - c0) / len(calls) * 1e6)
print("kernel", best, "us")

import pickle, time, numpy as np, sys
from teleprim.numerics.compiled import phase_filter_step
d = pickle.load(open('/work/s26/calls.pkl', 'rb'))
t, terms, calls = d['tables'], d['terms'], d['calls']
G, R = calls[0][0].shape
out = np.empty((G, R)); from teleprim.numerics.compiled import filter_work; work = filter_work(G, R)
worst = 0
for b, x, v, uv, ue, ref in calls:
    phase_filter_step(b, t, terms, x, v, uv, ue, out, work)
    worst = max(worst, np.max(np.abs(out - ref) / np.maximum(ref, 1e-300) * (ref > 1e-250)))
print("worst rel diff", worst)
best = 1e9
for rep in range(5):
    c0 = time.process_time()
    for b, x, v, uv, ue, ref in calls:
        phase_filter_step(b, t, terms, x, v, uv, ue, out, work)
    best = min(best, (time.process_time() - c0) / len(calls) * 1e6)
print("kernel", best, "us")

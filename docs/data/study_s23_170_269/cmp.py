import json, collections, sys
import numpy as np
from scipy.stats import wilcoxon
a = json.load(open('main/study.json')); b = json.load(open('new/study.json'))
def key(r): return (r['dataset'], r['subject'], r['trial'], r['mode'])
A = {key(r): r for r in a['rows']}; B = {key(r): r for r in b['rows']}
assert A.keys() == B.keys()
for m in ('human-only', 'human-sync', 'agent-sync'):
    ks = [k for k in A if k[3] == m]
    same = sum(A[k] == B[k] for k in ks)
    sa = sum(A[k]['success'] for k in ks); sb = sum(B[k]['success'] for k in ks)
    ca = np.mean([A[k]['collisions'] for k in ks]); cb = np.mean([B[k]['collisions'] for k in ks])
    ma = np.mean([A[k]['missed_holes'] for k in ks]); mb = np.mean([B[k]['missed_holes'] for k in ks])
    ta = np.mean([A[k]['execution_time'] for k in ks]); tb = np.mean([B[k]['execution_time'] for k in ks])
    print(f"{m}: identical rows {same}/{len(ks)}; success {sa} -> {sb}; collisions/trial {ca:.4f} -> {cb:.4f}; missed/trial {ma:.4f} -> {mb:.4f}; time {ta:.2f} -> {tb:.2f}")
ds = sorted({k[0] for k in A})
pa = np.array([sum(A[k]['success'] for k in A if k[0] == d and k[3] == 'human-sync') for d in ds])
pb = np.array([sum(B[k]['success'] for k in B if k[0] == d and k[3] == 'human-sync') for d in ds])
print("per-data-set human-sync: better", int((pb > pa).sum()), "worse", int((pb < pa).sum()), "same", int((pb == pa).sum()))
print("wilcoxon", wilcoxon(pb - pa, zero_method="wilcox"))
print("all-fail data sets main:", [d + 170 for d, x in zip(ds, pa) if x == 0], "new:", [d + 170 for d, x in zip(ds, pb) if x == 0])
print("new failures per data set:", {d + 170: 8 - int(x) for d, x in zip(ds, pb) if x < 8})
print("worse:", {d + 170: (int(x), int(y)) for d, x, y in zip(ds, pa, pb) if y < x})

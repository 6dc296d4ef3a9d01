"""Two bench/sharing_quality.py --json files, row by row: successes per setting, the runs whose
outcome differs, how many rows are identical in every field, and the exact McNemar test.

Run: python compare_runs.py A.json[.gz] B.json[.gz]
"""
import gzip
import json
import sys
from collections import Counter

from scipy.stats import binomtest


def key(r):
    return (r["setting"], r["seed"], r["axes"], r["speed"], r["auto"])


def load(path):
    with (gzip.open(path, "rt") if path.endswith(".gz") else open(path)) as f:
        return {key(r): r for r in json.load(f)}


a, b = load(sys.argv[1]), load(sys.argv[2])
keys = sorted((k for k in b if k in a), key=str)
sa, sb = Counter(), Counter()
fixed = lost = same_rows = 0
for k in keys:
    ra, rb = a[k], b[k]
    sa[k[0]] += bool(ra["success"])
    sb[k[0]] += bool(rb["success"])
    same_rows += ra == rb
    if (ra["success"], ra["holes"], ra["collisions"]) != (rb["success"], rb["holes"], rb["collisions"]):
        print(k, "A", ra["holes"], ra["collisions"], ra["success"], "-> B", rb["holes"], rb["collisions"], rb["success"])
    fixed += (not ra["success"]) and rb["success"]
    lost += ra["success"] and not rb["success"]
print("successes A", dict(sa), sum(sa.values()), "B", dict(sb), sum(sb.values()), "of", len(keys))
print(f"identical rows {same_rows}/{len(keys)}; fixed {fixed}, lost {lost}", end="")
if fixed + lost:
    print(f"; McNemar exact p = {binomtest(fixed, fixed + lost).pvalue:.3g}")
else:
    print()

"""Stop 29's agent-sync on data sets 170-269 (study seeds 170-269), compared per data set with
the human modes of docs/data/study_s23_170_269 (unchanged agents)."""
import gzip, json, sys
import numpy as np
from teleprim.evaluation.study import run_dataset_study

out = sys.argv[1]
r = run_dataset_study(100, 4, trials=2, modes=("agent-sync",), seed=170, data_seed=170, workers=2)
rows = [dict(x) for x in r.rows]
with gzip.open(out, "wt") as f:
    json.dump(rows, f, default=float)
old = json.load(gzip.open(sys.argv[2]))["rows"]
def per(rows, mode, key):
    d = {}
    for x in rows:
        if x["mode"] == mode:
            d.setdefault(x["dataset"], []).append(float(x[key]))
    return {k: float(np.mean(v)) for k, v in d.items()}
a_t, a_c, a_m = (per(rows, "agent-sync", k) for k in ("execution_time", "collisions", "missed_holes"))
fastest = sum(all(a_t[k] < per(old, m, "execution_time")[k] for m in ("human-only", "human-sync")) for k in a_t)
fewest = sum(all(a_c[k] <= per(old, m, "collisions")[k] and a_m[k] <= per(old, m, "missed_holes")[k]
                 for m in ("human-only", "human-sync")) for k in a_t)
t = np.array(list(a_t.values()))
from scipy import stats
ci = stats.t.interval(0.95, t.size - 1, loc=t.mean(), scale=stats.sem(t))
print("agent-sync", f"{t.mean():.2f} ± {t.std(ddof=1):.2f} [{ci[0]:.2f}, {ci[1]:.2f}]",
      "successes", sum(bool(x["success"]) for x in rows), "/", len(rows),
      "collisions", sum(x["collisions"] for x in rows), "missed", sum(x["missed_holes"] for x in rows))
print("fastest on", fastest, "of", len(a_t), "data sets; fewest (or tied) collisions and missed holes on", fewest)
bad = {}
for x in rows:
    if not x["success"]:
        bad[x["dataset"]] = bad.get(x["dataset"], 0) + 1
print("failing trials per data set", bad)

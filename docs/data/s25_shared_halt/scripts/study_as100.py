import sys, json
from teleprim.evaluation.study import run_dataset_study
r = run_dataset_study(100, 4, trials=2, modes=("agent-sync",), seed=170, data_seed=170, workers=2)
rows = [dict(x) for x in r.rows]
json.dump(rows, open(sys.argv[1], "w"), default=float)
print("successes", sum(bool(x["success"]) for x in rows), len(rows), "collisions", sum(x["collisions"] for x in rows),
      "missed", sum(x["missed_holes"] for x in rows))

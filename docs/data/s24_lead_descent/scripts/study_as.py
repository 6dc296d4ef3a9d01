import sys, json, os
sys.path.insert(0, '/work/s24')
import leadwin_lib  # noqa: the candidate when LEAD_DESCENT is set
from teleprim.evaluation.study import run_dataset_study
out = sys.argv[1]
r = run_dataset_study(30, 4, trials=2, modes=("agent-sync",), seed=270, data_seed=270, workers=2)
rows = [dict(x) for x in r.rows]
json.dump(rows, open(out, "w"), default=float)
ok = sum(bool(x.get("success")) for x in rows)
print(out, "successes", ok, "/", len(rows), "collisions", sum(x.get("collisions", 0) for x in rows),
      "missed", sum(x.get("missed_holes", 0) for x in rows))

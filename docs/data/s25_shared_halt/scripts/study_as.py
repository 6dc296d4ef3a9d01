"""The study's agent-sync sessions on data sets 300-329 (main, or the candidate with 'cand')."""
import sys, json
if len(sys.argv) > 2 and sys.argv[2] == 'cand':
    sys.path.insert(0, '/work/s25'); import nohalt_lib  # noqa: the candidate
from teleprim.evaluation.study import run_dataset_study
out = sys.argv[1]
r = run_dataset_study(30, 4, trials=2, modes=("agent-sync",), seed=300, data_seed=300, workers=2)
rows = [dict(x) for x in r.rows]
json.dump(rows, open(out, "w"), default=float)
ok = sum(bool(x.get("success")) for x in rows)
print(out, "successes", ok, "/", len(rows), "collisions", sum(x.get("collisions", 0) for x in rows),
      "missed", sum(x.get("missed_holes", 0) for x in rows))

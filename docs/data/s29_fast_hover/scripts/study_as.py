"""The study's agent-sync sessions on never-run data sets 380-409, 4 subjects x 2 trials each,
with whichever teleprim is imported (main's, or the branch's with PYTHONPATH=src)."""
import json
import sys

import teleprim
from teleprim.evaluation.study import run_dataset_study

out = sys.argv[1]
r = run_dataset_study(30, 4, trials=2, modes=("agent-sync",), seed=380, data_seed=380, workers=2)
rows = [dict(x) for x in r.rows]
with open(out, "w") as f:
    json.dump(rows, f, default=float)
ok = sum(bool(x.get("success")) for x in rows)
print(teleprim.__file__, out, "successes", ok, "/", len(rows), "collisions", sum(x.get("collisions", 0) for x in rows),
      "missed", sum(x.get("missed_holes", 0) for x in rows),
      "mean time", sum(x.get("execution_time", 0) for x in rows) / len(rows))

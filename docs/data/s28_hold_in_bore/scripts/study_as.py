"""The study's agent-sync sessions on data sets 350-379 (the default, or main's agent with
'base': no bores passed to the agent), 4 subjects x 2 trials each."""
import json
import sys

import teleprim.sim.session as session
from teleprim.evaluation.study import run_dataset_study

if len(sys.argv) > 2 and sys.argv[2] == "base":
    session.session_bores = lambda rig, names: None  # main's agent (workers are forked)
out = sys.argv[1]
r = run_dataset_study(30, 4, trials=2, modes=("agent-sync",), seed=350, data_seed=350, workers=2)
rows = [dict(x) for x in r.rows]
with open(out, "w") as f:
    json.dump(rows, f, default=float)
ok = sum(bool(x.get("success")) for x in rows)
print(out, "successes", ok, "/", len(rows), "collisions", sum(x.get("collisions", 0) for x in rows),
      "missed", sum(x.get("missed_holes", 0) for x in rows),
      "mean time", sum(x.get("execution_time", 0) for x in rows) / len(rows))

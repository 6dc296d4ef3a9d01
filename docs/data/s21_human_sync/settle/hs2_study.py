"""human-sync-only study (hs2 code): DATA_SEED SETTLE(None|float) OUT"""
import json, sys, collections
from teleprim.sharing.agents import HumanSynchronized
from teleprim.evaluation.study import run_dataset_study
from teleprim.io import json_ready
data_seed, settle, out = int(sys.argv[1]), (None if sys.argv[2] == "None" else float(sys.argv[2])), sys.argv[3]
d = list(HumanSynchronized.__init__.__defaults__); d[-1] = settle
HumanSynchronized.__init__.__defaults__ = tuple(d)
r = run_dataset_study(10, 4, trials=2, modes=("human-sync",), seed=0, data_seed=data_seed, workers=2)
json.dump(json_ready({"rows": r.rows}), open(out, "w"), indent=1)
tot = len(r.rows)
by = collections.defaultdict(lambda: 0)
for x in r.rows:
    by[x["dataset"]] += x["success"]
print(out, "settle", settle, HumanSynchronized.__init__.__defaults__, "trials", tot, "success", sum(x["success"] for x in r.rows),
      "missed", sum(x["missed_holes"] for x in r.rows), "coll", sum(x["collisions"] for x in r.rows),
      "time", round(sum(x["execution_time"] for x in r.rows) / tot, 2), dict(by))

"""human-sync-only study with the code on PYTHONPATH: DATA_SEED N OUT [json agent options]"""
import json, sys, collections
import teleprim
from teleprim.evaluation.study import run_dataset_study
from teleprim.io import json_ready
from teleprim.sharing.agents import HumanSynchronized
data_seed, n, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
opts = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
if opts:
    import inspect
    init = HumanSynchronized.__init__
    def patched(self, *a, **k):
        k = {**opts, **k}
        init(self, *a, **k)
    HumanSynchronized.__init__ = patched
print(teleprim.__file__, opts)
import os
axes = tuple(os.environ.get("AXES", "y").split(","))
r = run_dataset_study(n, 4, trials=2, modes=("human-sync",), seed=data_seed, data_seed=data_seed, workers=2, operator_axes=axes)
print("axes", axes)
json.dump(json_ready({"rows": r.rows}), open(out, "w"), indent=1)
tot = len(r.rows)
print(out, opts, "trials", tot, "success", sum(x["success"] for x in r.rows), "missed", sum(x["missed_holes"] for x in r.rows),
      "coll", sum(x["collisions"] for x in r.rows), "time", round(sum(x["execution_time"] for x in r.rows) / tot, 2))
by = collections.defaultdict(lambda: [0, 0])
for x in r.rows:
    by[x["dataset"] + data_seed][0] += x["success"]; by[x["dataset"] + data_seed][1] += 1
print({k: v[0] for k, v in sorted(by.items())})

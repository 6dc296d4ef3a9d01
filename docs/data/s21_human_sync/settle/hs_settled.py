"""Scratch: human-sync with the lag test's sd taken as min(sd now, sd AHEAD s on at the learned pace).
Python loop only (compiled cycles off). Args: DATA_SEED NSETS AHEAD OUT [WAIT]"""
import json, sys, math, collections
import numpy as np
from teleprim.sharing.agents import HumanSynchronized
from teleprim.numerics.compiled import operator_lags
from teleprim.evaluation.study import run_dataset_study
from teleprim.io import json_ready
data_seed, nsets, ahead, out = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
wait = float(sys.argv[5]) if len(sys.argv) > 5 else 3.0
HumanSynchronized.compiled_cycles = lambda self, dt: None

def lags(self, position):
    if self.wait_for_operator is None or not self._has_follow:
        return False
    ph = self.model.phase
    s = float(ph.wrap(self.s))
    step = self._lag_step(s)
    _, xin, env, mean, var, lag = self._lag_tables()
    if ahead > 0:
        xin[0], xin[1] = s + step * ahead * 100, s + step * (ahead * 100 + 1)
        operator_lags(xin, env, mean, var, position, self._follow, lag, self.wait_for_operator)
        var_ahead = var[0].copy()
    xin[0], xin[1] = s, s + step
    operator_lags(xin, env, mean, var, position, self._follow, lag, self.wait_for_operator)
    model_goal, frame_goal, frame_scale, abs_scale, slack = lag
    for d in range(position.shape[0]):
        if not self._follow[d]:
            continue
        centre = frame_goal[d] + (mean[0, d] - model_goal[d]) * frame_scale[d]
        moving = (mean[1, d] - mean[0, d]) * frame_scale[d]
        v = min(var[0, d], var_ahead[d]) if ahead > 0 else var[0, d]
        sd = math.sqrt(v) * abs_scale[d]
        off = position[d] - centre
        if off * moving < 0 and abs(off) > self.wait_for_operator * sd + slack[d]:
            return True
    return False
HumanSynchronized.operator_lags = lags
HumanSynchronized.__init__.__defaults__ = (None, wait, 2.0, 0.2)
r = run_dataset_study(nsets, 4, trials=2, modes=("human-sync",), seed=0, data_seed=data_seed, workers=2)
json.dump(json_ready({"rows": r.rows}), open(out, "w"), indent=1)
tot = len(r.rows)
by = collections.defaultdict(lambda: 0)
for x in r.rows:
    by[x["dataset"]] += x["success"]
print(out, "ahead", ahead, "wait", wait, "trials", tot, "success", sum(x["success"] for x in r.rows), "missed", sum(x["missed_holes"] for x in r.rows),
      "coll", sum(x["collisions"] for x in r.rows), "time", round(sum(x["execution_time"] for x in r.rows) / tot, 2), dict(by))

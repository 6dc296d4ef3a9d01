"""Trace study data set 2 of data_seed 50 (generator seed 52): agent-sync trials."""
import sys, json
import numpy as np
from teleprim.evaluation.study import learn_dataset, draw_subject, trial_seed, _run_trial, MODES
from teleprim.data.synth import synth_rig
from teleprim.sim.operators import ReactiveOperator
from teleprim.sim.session import run_session
gen = int(sys.argv[1]) if len(sys.argv) > 1 else 52
sseed = int(sys.argv[2]) if len(sys.argv) > 2 else 2
settings = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
mode = sys.argv[4] if len(sys.argv) > 4 else "agent-sync"
model, info = learn_dataset(gen)
print(info)
rig = synth_rig()
for k in range(4):
    sub = draw_subject(sseed, k)
    for j in range(2):
        ts = trial_seed(sseed, k, j)
        op = ReactiveOperator(rig, model.names, sub)
        res = run_session(model, mode, rig, op, ("y",), seed=ts,
                          agent_options=MODES[mode].agent_options(clock="filter", clock_settings=settings))
        ev = res.events
        print(k, j, "time", round(res.execution_time, 2), "coll", ev.collisions, "inserted", ev.n_inserted,
              "missed", ev.missed_holes, "order", getattr(ev, "order", None))

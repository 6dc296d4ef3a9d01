"""human-sync trials of study data set GEN (study seed SSEED) with agent options JSON."""
import sys, json
import numpy as np
from teleprim.evaluation.study import learn_dataset, draw_subject, trial_seed, MODES
from teleprim.data.synth import synth_rig
from teleprim.sim.operators import ReactiveOperator
from teleprim.sim.session import run_session
gen, sseed = int(sys.argv[1]), int(sys.argv[2])
opts = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
model, info = learn_dataset(gen)
rig = synth_rig()
tot = [0, 0, 0, 0.0]
for k in range(4):
    sub = draw_subject(sseed, k)
    for j in range(2):
        ts = trial_seed(sseed, k, j)
        op = ReactiveOperator(rig, model.names, sub)
        o = {**MODES["human-sync"].agent_options(), **opts}
        res = run_session(model, "human-sync", rig, op, ("y",), seed=ts, agent_options=o)
        ev = res.events
        tot[0] += ev.success; tot[1] += ev.collisions; tot[2] += len(ev.missed_holes); tot[3] += res.execution_time
        print(k, j, "time", round(res.execution_time, 2), "coll", ev.collisions, "missed", ev.missed_holes, flush=True)
print("gen", gen, opts, "success", tot[0], "/8 coll", tot[1], "missed", tot[2], "time", round(tot[3] / 8, 2))

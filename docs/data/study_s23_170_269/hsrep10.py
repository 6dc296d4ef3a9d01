import sys, json, numpy as np, teleprim
from teleprim.data.synth import synthesize
from teleprim.evaluation.study import learn_dataset
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session
out = []
for gen in range(int(sys.argv[1]), int(sys.argv[2])):
    model, _ = learn_dataset(gen)
    ds = synthesize(5, seed=gen)
    for speed in (0.75, 1.0, 1.25):
        r = run_session(model, "human-sync", ds.rig, ReplayOperator(ds.demos[4], speed), ("y",))
        ev = r.events
        out.append((gen, speed, ev.collisions, ev.n_inserted, len(ev.missed_holes)))
        print(gen, speed, ev.collisions, ev.n_inserted, len(ev.missed_holes), flush=True)
ok = sum(c == 0 and m == 0 for _, _, c, _, m in out)
print(teleprim.__file__, "success", ok, "of", len(out), "collisions", sum(o[2] for o in out), "inserted", sum(o[3] for o in out))

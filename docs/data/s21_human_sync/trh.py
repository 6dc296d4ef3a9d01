"""Trace a study trial: GEN SSEED K J MODE [SETTINGS] -> op state, agent u, X, hole distance; collision onsets."""
import sys, json
import numpy as np
from teleprim.evaluation.study import learn_dataset, draw_subject, trial_seed, MODES
from teleprim.data.synth import synth_rig
from teleprim.sim.operators import ReactiveOperator
from teleprim.sim.session import run_session
gen, sseed, k, j = (int(a) for a in sys.argv[1:5])
mode = sys.argv[5]
settings = json.loads(sys.argv[6]) if len(sys.argv) > 6 else {}
every = float(sys.argv[7]) if len(sys.argv) > 7 else 0.25
model, info = learn_dataset(gen)
print(info)
rig = synth_rig()
sub = draw_subject(sseed, k); ts = trial_seed(sseed, k, j)
print("subject", sub)
op = ReactiveOperator(rig, model.names, sub)
log = []
orig = op.command
def cmd(t, position, force=0.0):
    out = orig(t, position, force)
    log.append((t, op.state, op.hole, position.copy(), float(force)))
    return out
op.command = cmd
res = run_session(model, mode, rig, op, ("y",), seed=ts,
                  agent_options=MODES[mode].agent_options(clock="filter", clock_settings=settings))
ev = res.events
print("time", res.execution_time, "coll", ev.collisions, "inserted", ev.n_inserted, "missed", ev.missed_holes)
uu = res.s / (2 * np.pi)
ia, iy, ib = 0, 1, 2
last = -1e9
prev_coll = False
for (t, st, h, p, f) in log:
    i = min(np.searchsorted(res.t, t), res.t.size - 1)
    x = res.X[i]
    d = np.hypot(*(rig.holes - x[[ia, ib]]).T)
    below = x[iy] < rig.plate_height
    coll = below and (d.min() > rig.clearance)
    mark = ""
    if coll and not prev_coll:
        mark = " <== COLLISION"
    prev_coll = coll
    if t - last < every and not mark: continue
    last = t
    print(f"t {t:6.2f} op {st:9s} hole {h} agent_u {uu[i] % 1:.3f} X {np.round(x, 1)} dist {d.min():4.1f} (hole {d.argmin()}) force {f:5.2f}{mark}")

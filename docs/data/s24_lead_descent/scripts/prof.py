import cProfile, pstats, time, sys
import numpy as np
from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session
ds = synthesize(5, seed=0)
model = learn(ds.demos[:4], kind="rhythmic")
op = ds.demos[4]
duration = op.t[-1] - op.t[0]
run_session(model, "agent-sync", ds.rig, ReplayOperator(op, 4.0), ("y",))
best = 1e9
for _ in range(3):
    c0 = time.process_time()
    r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, duration / 20.0), ("y",))
    best = min(best, time.process_time() - c0)
n = r.t.size
print(f"{best/n*1e6:.1f} us/cycle, {20/best:.1f}x")
if len(sys.argv) > 1:
    pr = cProfile.Profile(); pr.enable()
    run_session(model, "agent-sync", ds.rig, ReplayOperator(op, duration / 20.0), ("y",))
    pr.disable()
    pstats.Stats(pr).sort_stats("tottime").print_stats(30)

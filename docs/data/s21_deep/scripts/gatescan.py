"""For models of study data sets and bench settings: the y axis's gated bottoms and all
up-turns' lags (cycle fraction and seconds), and x/z up-turn lags."""
import sys
sys.path.insert(0, "bench")  # run from the checkout
import numpy as np
from teleprim.sharing.phase_filter import PhaseFilter, path_turns, TurnGate
from teleprim.evaluation.study import learn_dataset
import sharing_quality as sq

def report(tag, model):
    f = PhaseFilter(model, [0, 1, 2])
    G = f.grid.size
    out = []
    for d, name in enumerate("xyz"):
        band = 0.5 * f.spread[d]
        e, c, sg = path_turns(f.mean[d], band, True)
        lag = (c - e) % G / G
        ups = [(round(f.grid[ei], 3), round(l, 3), round(l * f.duration, 2)) for ei, l, s in zip(e, lag, sg) if s > 0]
        out.append(f"{name}: " + " ".join(f"{u}:{l}c/{s}s" for u, l, s in ups))
    print(tag, f"T={f.duration:.2f}", " | ".join(out), flush=True)

which = sys.argv[1]
if which == "study":
    for s in range(int(sys.argv[2]), int(sys.argv[3])):
        model, info = learn_dataset(s)
        report(f"study{s}", model)
else:
    for s in range(int(sys.argv[2]), int(sys.argv[3])):
        ds, model, op, prog = sq.make_case_data(which, s)
        report(f"{which}{s}", model)

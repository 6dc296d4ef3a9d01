"""Alignment and reproduction quality of the EM variants on ``teleprim synth`` data.

Run: ``python bench/quality.py [--seeds 0-9] [--variants sequence,literal,alpha25]``

For each seed, 4 synthetic demos are learned; the table gives the mean alignment error of
the non-reference demos against the generator's truth (% of a cycle, scored on the nominal
path) and the rig check of one autonomous cycle (holes inserted, collisions).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.evaluation.metrics import alignment_error
from teleprim.learning.phases import demo_progress
from teleprim.task.rig import evaluate_path

VARIANTS = {
    "sequence": {},
    "literal": {"alignment": "literal"},
    "alpha25": {"alpha_x": 25.0},
}


def seeds_arg(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def evaluate(seed: int, **kwargs):
    ds = synthesize(4, seed)
    t0 = time.perf_counter()
    model = learn(ds.demos, kind="rhythmic", **kwargs)
    fit = time.perf_counter() - t0
    ref = model.training.reference
    p_ref = np.interp(np.asarray(model.training.times[ref]), ds.demos[ref].t, ds.progress[ref])
    errs = [alignment_error(p_ref, ds.progress[j], demo_progress(model, j, d.t), ds.nominal).mean()
            for j, d in enumerate(ds.demos) if j != ref]
    report = evaluate_path(ds.rig, model.names, model.reproduce().X)
    return fit, 100 * np.mean(errs), 100 * np.max(errs), report, model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=seeds_arg, default=list(range(10)))
    ap.add_argument("--variants", default="sequence,literal,alpha25")
    args = ap.parse_args()
    print(f"{'variant':10s} {'seed':>4s} {'K':>4s} {'it':>3s} {'fit s':>6s} {'align mean%':>11s} "
          f"{'align max%':>10s} {'holes':>5s} {'coll':>4s}")
    for name in args.variants.split(","):
        ok, means = 0, []
        for seed in args.seeds:
            fit, mean, worst, rep, m = evaluate(seed, **VARIANTS[name])
            ok += rep.n_inserted == 4 and rep.collisions == 0
            means.append(mean)
            print(f"{name:10s} {seed:4d} {m.training.components:4d} {m.training.iterations:3d} "
                  f"{fit:6.2f} {mean:11.2f} {worst:10.2f} {rep.n_inserted:5d} {rep.collisions:4d}", flush=True)
        print(f"{name:10s} success {ok}/{len(args.seeds)}, alignment mean {np.mean(means):.2f}% "
              f"(range {np.min(means):.2f}-{np.max(means):.2f})")


if __name__ == "__main__":
    main()

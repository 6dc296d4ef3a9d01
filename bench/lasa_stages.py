"""Where a LASA reproduction leaves the demos' mean shape: stage by stage, per shape.

    python bench/lasa_stages.py                       # the 12 tuning shapes, seed 0
    python bench/lasa_stages.py --shapes Angle,CShape --seeds 1,2

Every number is a ratio: the stage's Chamfer distance to the demos' mean shape over the DTW
average's (:mod:`teleprim.evaluation.lasa`). Stages of the EM (``learn(method="em")``):

- ``retimed``: the EM's re-timed demos (each demo's positions where its estimated progress
  reaches the reference's clock), averaged;
- ``gmr``: GMR of the positions given the phase, from the final GMM;
- ``fb`` / ``nofb``: the rollout from the demos' mean start to their mean goal, with and
  without position feedback;

each for three encodings: ``before`` (EM refit from segments of the reference, on the
reference's clock: ``encoding="em"`` with the common clock switched off), ``tiled`` (the
phase-tiled encoding on the reference's clock) and ``final`` (tiled on the common clock, the
default).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def run(shape: str, seed: int) -> dict:
    import teleprim.learning.learn as L
    import teleprim.learning.learners as LL
    from teleprim.data.lasa import lasa_dataset
    from teleprim.evaluation.lasa import chamfer, dtw_average
    from teleprim.learning.features import prepare
    from teleprim.numerics.series import at_progress

    ds = lasa_dataset(shape, seed=seed)
    M = ds.mean_shape()
    start = np.mean([d.X[0] for d in ds.demos], axis=0)
    goal = np.mean([d.X[-1] for d in ds.demos], axis=0)
    a = chamfer(dtw_average(ds.demos), M)
    out: dict = {"shape": shape, "seed": seed, "avg": a / ds.extent}
    common = LL.common_clock

    def reference_clock(p):  # the identity: progress stays on the reference's clock
        return np.linspace(0.0, 1.0, len(p[0]))

    try:
        for name, enc, clock in (("before", "em", reference_clock), ("tiled", "tiled", reference_clock),
                                 ("final", "tiled", common)):
            LL.common_clock = clock
            m = L.learn(ds.demos, kind="discrete", seed=seed, encoding=enc)
            tr = m.training
            n = tr.n_samples
            u = np.linspace(0.0, 1.0, n)
            if name == "before":
                P = prepare(ds.demos, "discrete", n)
                rt = [at_progress(u, np.asarray(p), X) for p, X in zip(tr.progress, P.positions)]
                out["retimed"] = chamfer(np.mean(rt, axis=0), M) / a
            S = m.phase.from_progress(u)
            Xg = m.envelope_regressor.predict(np.broadcast_to(S.reshape(1, -1, 1), (m.n_dofs, n, 1)))[..., 0].T
            out[f"gmr_{name}"] = chamfer(Xg, M) / a
            out[f"fb_{name}"] = chamfer(m.reproduce(start=start, goal=goal).X, M) / a
            out[f"nofb_{name}"] = chamfer(m.reproduce(start=start, goal=goal, feedback=False).X, M) / a
            out["K"] = tr.components
    finally:
        LL.common_clock = common
    return out


KEYS = ("retimed", "gmr_before", "fb_before", "nofb_before", "gmr_tiled", "fb_tiled",
        "gmr_final", "fb_final", "nofb_final")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", default="tuning", help="all, tuning, held-out or comma-separated names")
    ap.add_argument("--seeds", default="0")
    args = ap.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from lasa import parse_seeds, parse_shapes

    rows = [run(s, k) for s in parse_shapes(args.shapes) for k in parse_seeds(args.seeds)]
    print(f"{'shape':17s} seed   K avg %  " + " ".join(f"{k:>11s}" for k in KEYS))
    for o in rows:
        print(f"{o['shape']:17s} {o['seed']:4d} {o['K']:3d} {100 * o['avg']:5.2f} "
              + " ".join(f"{o[k]:11.2f}" for k in KEYS))
    print(f"{'median':33s}" + " ".join(f"{np.median([o[k] for o in rows]):11.2f}" for k in KEYS))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())

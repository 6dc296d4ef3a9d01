"""Where a LASA reproduction leaves the demos' mean shape: stage by stage, per shape.

    python bench/lasa_stages.py                       # the 12 tuning shapes, seed 0
    python bench/lasa_stages.py --shapes Angle,CShape --seeds 1,2

Every number is a ratio: the stage's Chamfer distance to the demos' mean shape over the DTW
average's (:mod:`teleprim.evaluation.lasa`). Stages of the EM (``learn(method="em")``), for
two alignments: ``em`` (the asynchronous EM's phases alone: the default of the last stop,
``TiledEncoding.alignment_passes = 0``) and ``final`` (then the phase step against the tiled
encoding's model, :func:`teleprim.learning.async_em.realign`, the default):

- ``retimed``: the demos re-timed by the alignment onto the model's (common) clock and
  averaged;
- ``gmr``: GMR of the positions given the phase, from the final GMM;
- ``fb`` / ``nofb``: the rollout from the demos' mean start to their mean goal, with and
  without position feedback.

``dtw_sg``: the DTW average of the learner's Savitzky-Golay-smoothed positions (1.00: the
smoothing costs nothing). ``w.25`` / ``3K``: GMR positions of the tiled encoding of the final
re-timed demos with half the window width / three times K (the encoding's resolution).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lasa import pair, parse_seeds, parse_shapes  # noqa: E402  (bench/lasa.py, beside this file)


def run(shape: str, seed: int) -> dict:
    import teleprim.learning.learn as L
    import teleprim.learning.learners as LL
    from teleprim.evaluation.lasa import chamfer, retimed_demos, retimed_mean
    from teleprim.learning.baselines import TILE_WIDTH, dtw_align, phase_tiled_gmm
    from teleprim.numerics.series import at_progress

    ds, M, start, goal, a = pair(shape, seed)
    out: dict = {"shape": shape, "seed": seed, "avg": a / ds.extent}

    def gmr_positions(m):
        n = m.training.n_samples
        S = m.phase.from_progress(np.linspace(0.0, 1.0, n))
        return m.envelope_regressor.predict(np.broadcast_to(S.reshape(1, -1, 1), (m.n_dofs, n, 1)))[..., 0].T

    passes = LL.TiledEncoding.alignment_passes
    try:
        for name, p in (("em", 0), ("final", passes)):
            LL.TiledEncoding.alignment_passes = p
            m = L.learn(ds.demos, kind="discrete", seed=seed)
            out[f"retimed_{name}"] = chamfer(retimed_mean(m, ds.demos), M) / a
            out[f"gmr_{name}"] = chamfer(gmr_positions(m), M) / a
            out[f"fb_{name}"] = chamfer(m.reproduce(start=start, goal=goal).X, M) / a
            out[f"nofb_{name}"] = chamfer(m.reproduce(start=start, goal=goal, feedback=False).X, M) / a
            out["K"] = m.training.components
        # The final model's demos, re-timed, for the encodings below.
        tr = m.training
        P, R = retimed_demos(m, ds.demos)
        u = np.linspace(0.0, 1.0, tr.n_samples)
        reg = L.regularization(P.observed, m.phase)
        for label, K, w in (("w.25", tr.components, TILE_WIDTH / 2), ("3K", 3 * tr.components, TILE_WIDTH)):
            g = phase_tiled_gmm(R, [u] * len(R), m.phase, K, reg, width=w)
            out[label] = chamfer(gmr_positions(dataclasses.replace(m, gmm=g)), M) / a
        prog = dtw_align(list(P.positions), P.reference)
        out["dtw_sg"] = chamfer(np.mean([at_progress(u, q, x) for x, q in zip(P.positions, prog)], 0), M) / a
    finally:
        LL.TiledEncoding.alignment_passes = passes
    return out


KEYS = ("dtw_sg", "retimed_em", "gmr_em", "fb_em", "retimed_final", "gmr_final", "fb_final",
        "nofb_final", "w.25", "3K")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", default="tuning", help="all, tuning, held-out or comma-separated names")
    ap.add_argument("--seeds", default="0")
    args = ap.parse_args(argv)

    print(f"{'shape':17s} seed   K avg %  " + " ".join(f"{k:>13s}" for k in KEYS))
    rows = []
    for s in parse_shapes(args.shapes):
        for k in parse_seeds(args.seeds):
            o = run(s, k)
            rows.append(o)
            print(f"{o['shape']:17s} {o['seed']:4d} {o['K']:3d} {100 * o['avg']:5.2f} "
                  + " ".join(f"{o[k]:13.2f}" for k in KEYS), flush=True)
    print(f"{'median':33s}" + " ".join(f"{np.median([o[k] for o in rows]):13.2f}" for k in KEYS))
    print(f"{'worst':33s}" + " ".join(f"{np.max([o[k] for o in rows]):13.2f}" for k in KEYS))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())

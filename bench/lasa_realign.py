"""What realign's model is fitted to and what it scores paths by, on LASA pairs.

    python bench/lasa_realign.py --shapes tuning --seeds 0-8     # the 108 tuning pairs
    python bench/lasa_realign.py --shapes Line --seeds 4

For every pair, ``learn(kind="discrete")`` (the EM) with the four settings of
:func:`teleprim.learning.async_em.realign`'s ``once_per_phase`` (``once``: the model fitted
to every demo sampled once per grid phase; ``fall``: to its samples at their current
phases) and ``phase_prior`` (``p(o|s)`` or ``p(o,s)``); ``fall p(o,s)`` is the behaviour
before docs/lasa.md's section 5, ``once p(o|s)`` the default. Printed: the demos re-timed by
the EM's alignment onto the model's clock and averaged (``retimed``) and the rollout from the
demos' mean start to their mean goal (``fb``), each as its Chamfer distance to the demos'
mean shape over the DTW average's (:mod:`teleprim.evaluation.lasa`).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lasa import pair, parse_seeds, parse_shapes  # noqa: E402  (bench/lasa.py, beside this file)

SETTINGS = {"fall p(o,s)": (False, True), "fall p(o|s)": (False, False),
            "once p(o,s)": (True, True), "once p(o|s)": (True, False)}


def run(shape: str, seed: int) -> dict:
    import teleprim.learning.learn as L
    import teleprim.learning.learners as LL
    from teleprim.evaluation.lasa import chamfer, retimed_mean

    ds, M, start, goal, a = pair(shape, seed)
    out: dict = {"shape": shape, "seed": seed}
    enc = LL.TiledEncoding
    saved = enc.alignment_once_per_phase, enc.alignment_phase_prior
    try:
        for name, (once, prior) in SETTINGS.items():
            enc.alignment_once_per_phase, enc.alignment_phase_prior = once, prior
            m = L.learn(ds.demos, kind="discrete", seed=seed)
            out[f"retimed {name}"] = chamfer(retimed_mean(m, ds.demos), M) / a
            out[f"fb {name}"] = chamfer(m.reproduce(start=start, goal=goal).X, M) / a
    finally:
        enc.alignment_once_per_phase, enc.alignment_phase_prior = saved
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", default="tuning", help="all, tuning, held-out or comma-separated names")
    ap.add_argument("--seeds", default="0-8")
    args = ap.parse_args(argv)

    keys = [f"{stage} {name}" for stage in ("retimed", "fb") for name in SETTINGS]
    print(f"{'shape':17s} seed " + " ".join(f"{k:>19s}" for k in keys))
    rows = []
    for k in parse_seeds(args.seeds):
        for s in parse_shapes(args.shapes):
            o = run(s, k)
            rows.append(o)
            print(f"{s:17s} {k:4d} " + " ".join(f"{o[c]:19.2f}" for c in keys), flush=True)
    for label, f in (("median", np.median), ("worst", np.max)):
        print(f"{label:22s} " + " ".join(f"{f([o[c] for o in rows]):19.2f}" for c in keys))
    print(f"{'pairs > 1.5':22s} " + " ".join(f"{sum(o[c] > 1.5 for o in rows):19d}" for c in keys))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())

"""Cost of the DTW baselines against the asynchronous EM, on the same data, in one run.

Run: ``python bench/dtw.py``

4 demos x 1000 samples x 3 DOFs of ``teleprim synth`` data, K from the EM's rule for all.
Prints each step's time and its ratio to the EM's whole fit measured in the same run:
DTW pre-alignment alone (dtaidistance, C), each baseline's full ``learn``, and the EM's.
"""

from __future__ import annotations

import time

import numpy as np

from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.learning.baselines import dtw_align
from teleprim.learning.features import prepare


def best_of(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ds = synthesize(4, 0)
    ts = prepare(ds.demos, "rhythmic", 1000)
    em = learn(ds.demos, kind="rhythmic")
    K = em.training.components
    t_em = best_of(lambda: learn(ds.demos, kind="rhythmic", components=K))
    rows = [
        ("DTW on positions (3 warping paths)", best_of(lambda: dtw_align(list(ts.positions), ts.reference))),
        ("DTW on forcing terms (3 warping paths)", best_of(lambda: dtw_align(list(ts.forcing), ts.reference))),
        ("learn --method dtw-gmr", best_of(lambda: learn(ds.demos, kind="rhythmic", method="dtw-gmr", components=K))),
        ("learn --method dtw-dmp", best_of(lambda: learn(ds.demos, kind="rhythmic", method="dtw-dmp", components=K))),
        ("learn --method em", t_em),
    ]
    print(f"4 demos x 1000 samples x 3 DOFs, K={K}; ratio = time / EM's learn time")
    for name, t in rows:
        print(f"  {name:40s} {t:8.3f} s   ratio {t / t_em:6.3f}")


if __name__ == "__main__":
    main()

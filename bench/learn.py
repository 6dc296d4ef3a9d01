"""EM fit time against scikit-learn's GaussianMixture on the same points, in one run.

Run: ``python bench/learn.py`` (add ``--quick`` for a short run).

Prints, for 4 demos x 1000 samples x 3 DOFs of ``teleprim synth`` data: the asynchronous
EM's fit time (learning only: the EM iterations, excluding file loading), scikit-learn's
``GaussianMixture.fit`` on the same 4000 points (forcing terms, positions and the EM's final
phases) with the same K and the same number of iterations, and their ratio; then how the EM's
time grows with the number of demos (2, 4, 8, 16) and with the samples per demo. Ratios,
not absolute times, are what to compare across machines: both run in the same process.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from teleprim.data.synth import synthesize
from teleprim.dmp.phase import make_phase
from teleprim.learning.async_em import fit_async_em, initial_alignment
from teleprim.learning.features import prepare
from teleprim.learning.learn import REG_RELATIVE, default_components


def em_inputs(n_demos: int, n_samples: int, seed: int = 0):
    ds = synthesize(n_demos, seed)
    ts = prepare(ds.demos, "rhythmic", n_samples)
    phase = make_phase("rhythmic", ts.durations[ts.reference])
    obs = ts.observed
    scale = np.append(np.var(np.vstack(obs), axis=0), np.var(phase.from_progress(np.linspace(0, 1, n_samples))))
    return ts, phase, obs, REG_RELATIVE * scale


def time_em(ts, phase, obs, reg, K, repeats):
    best, result = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        init = initial_alignment(ts.alignment_features, ts.reference)
        result = fit_async_em(obs, ts.reference, phase, K, reg=reg, initial_progress=init,
                              max_iter=30, tol=1e-3)
        best = min(best, time.perf_counter() - t0)
    return best, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    args = parser.parse_args()
    repeats = 1 if args.quick else 3
    from sklearn.mixture import GaussianMixture

    ts, phase, obs, reg = em_inputs(4, 1000)
    K = default_components(ts)
    t_em, res = time_em(ts, phase, obs, reg, K, repeats)
    Z = np.vstack([np.column_stack([o, phase.from_progress(u) % (2 * np.pi)])
                   for o, u in zip(obs, res.progress)])
    t_sk = np.inf
    for _ in range(repeats):
        gm = GaussianMixture(K, covariance_type="full", max_iter=res.iterations, tol=0.0,
                             reg_covar=float(reg.min()), init_params="random_from_data", random_state=0)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm.fit(Z)
        t_sk = min(t_sk, time.perf_counter() - t0)
    print(f"4 demos x 1000 samples x 3 DOFs, K={K}, {res.iterations} iterations")
    print(f"  teleprim EM        {t_em:8.3f} s")
    print(f"  sklearn GMM        {t_sk:8.3f} s  (same points, K, iterations)")
    print(f"  ratio EM / sklearn {t_em / t_sk:8.2f}   (target <= 2)")

    print("growth with demos (1000 samples each, same K):")
    base = None
    for k in ([2, 4, 8] if args.quick else [2, 4, 8, 16]):
        t, r = time_em(*em_inputs(k, 1000), K, 1)
        per = t / r.iterations
        base = base or per / k
        print(f"  {k:3d} demos  {t:7.3f} s  {r.iterations:3d} it  per iteration {1e3 * per:7.1f} ms"
              f"  per iteration per demo / 2-demo value {per / k / base:5.2f}")
    print("growth with samples per demo (4 demos, same K):")
    base = None
    for n in ([250, 500, 1000] if args.quick else [250, 500, 1000, 2000]):
        t, r = time_em(*em_inputs(4, n), K, 1)
        per = t / r.iterations
        base = base or per / n
        print(f"  {n:5d} samples  {t:7.3f} s  {r.iterations:3d} it  per iteration {1e3 * per:7.1f} ms"
              f"  per iteration per sample / 250-sample value {per / n / base:5.2f}")


if __name__ == "__main__":
    main()

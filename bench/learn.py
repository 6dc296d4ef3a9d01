"""EM fit time against scikit-learn's GaussianMixture on the same points, in one run.

Run: ``python bench/learn.py`` (add ``--quick`` for a short run).

Prints, for 4 demos x 1000 samples x 3 DOFs of ``teleprim synth`` data: the asynchronous
EM's fit time (the initial alignment and the EM iterations, excluding file loading and the
final re-timing), scikit-learn's ``GaussianMixture.fit`` on the same 4000 points (forcing
terms, positions and the EM's final phases) with the same K and the same number of
iterations, and their ratio per iteration; then how the EM's time grows with the number of
demos (2, 4, 8, 16) and with the samples per demo; then the whole ``teleprim learn``
command on those 4 demos, as a subprocess: cold (numba's cache empty, as on the first run after
installation: a fresh ``NUMBA_CACHE_DIR``) and warm (the kernels loaded from that cache, as on
every later run), and the start-up floor of any process that calls a compiled kernel (import
numpy and numba, numba's first dispatch). Ratios, not absolute times, are what to compare
across machines: everything runs in the same process (or from it). Times are given as wall
time and as CPU time of this process (or the subprocess): on a machine shared with other
work the CPU time is the steadier of the two. BLAS runs on one thread for both libraries
(threadpoolctl), so neither gains from cores the other does not use.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

from teleprim.data.synth import synthesize, write_dataset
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
    """Best wall and CPU time of the initial alignment plus the EM, over ``repeats``."""
    best, best_cpu, result = np.inf, np.inf, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        init = initial_alignment(ts.alignment_features, ts.reference)
        result = fit_async_em(obs, ts.reference, phase, K, reg=reg, initial_progress=init,
                              max_iter=30, tol=1e-3)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, result


def _timed_run(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU time (user + system) of one subprocess."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


#: The least a process that calls a compiled kernel pays: numpy, numba and numba's first
#: dispatch (its registries; it imports scipy.linalg), loading one kernel from the cache.
FLOOR = ("import numpy as np; from teleprim.numerics.compiled_em import isotonic_increasing; "
         "isotonic_increasing(np.zeros(3))")


def time_command(n_demos: int, repeats: int) -> dict[str, tuple[float, float]]:
    """Wall and CPU time of ``teleprim learn`` on ``n_demos`` synthetic demo files.

    Returns ``{"cold": ..., "warm": ..., "floor": ...}``: the first run with an empty numba
    cache (a fresh ``NUMBA_CACHE_DIR``, so every kernel is compiled), the best of ``repeats``
    later runs with that cache, and the best of ``repeats`` runs of :data:`FLOOR`.
    """
    with tempfile.TemporaryDirectory() as tmp:
        paths = [str(p) for p in write_dataset(synthesize(n_demos, 0), tmp)]
        cmd = [sys.executable, "-m", "teleprim.cli", "learn", *paths, "-o",
               os.path.join(tmp, "model.json"), "--quiet"]
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba-cache")}
        out = {"cold": _timed_run(cmd, env)}
        runs = [_timed_run(cmd, env) for _ in range(repeats)]
        out["warm"] = (min(r[0] for r in runs), min(r[1] for r in runs))
        runs = [_timed_run([sys.executable, "-c", FLOOR], env) for _ in range(repeats)]
        out["floor"] = (min(r[0] for r in runs), min(r[1] for r in runs))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    args = parser.parse_args()
    repeats = 1 if args.quick else 3
    from sklearn.mixture import GaussianMixture
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        ts, phase, obs, reg = em_inputs(4, 1000)
        K = default_components(ts)
        time_em(ts, phase, obs, reg, K, 1)  # load the compiled kernels
        t_em, c_em, res = time_em(ts, phase, obs, reg, K, repeats)
        Z = np.vstack([np.column_stack([o, phase.from_progress(u) % (2 * np.pi)])
                       for o, u in zip(obs, res.progress)])
        t_sk, c_sk = np.inf, np.inf
        for _ in range(repeats):
            gm = GaussianMixture(K, covariance_type="full", max_iter=res.iterations, tol=0.0,
                                 reg_covar=float(reg.min()), init_params="random_from_data",
                                 random_state=0)
            t0, c0 = time.perf_counter(), time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gm.fit(Z)
            t_sk, c_sk = min(t_sk, time.perf_counter() - t0), min(c_sk, time.process_time() - c0)
        it_sk = max(int(gm.n_iter_), 1)
        print(f"4 demos x 1000 samples x 3 DOFs, K={K}, EM {res.iterations} iterations, "
              f"sklearn {it_sk}")
        print("                       wall        CPU")
        print(f"  teleprim EM        {t_em:7.3f} s  {c_em:7.3f} s  (initial alignment + EM)")
        print(f"  sklearn GMM        {t_sk:7.3f} s  {c_sk:7.3f} s  (same points, K, iterations)")
        print(f"  ratio per iteration EM / sklearn   wall {t_em / res.iterations / (t_sk / it_sk):5.2f}"
              f"   CPU {c_em / res.iterations / (c_sk / it_sk):5.2f}   (target <= 1)")

        print("growth with demos (1000 samples each, same K; CPU time):")
        rows = []
        for k in ([2, 4, 8] if args.quick else [2, 4, 8, 16]):
            _, c, r = time_em(*em_inputs(k, 1000), K, 1)
            rows.append((k, c, c / r.iterations))
        base = rows[0][2] / rows[0][0]
        for k, c, per in rows:
            print(f"  {k:3d} demos  {c:7.3f} s  per iteration {1e3 * per:7.1f} ms"
                  f"  per iteration per demo / 2-demo value {per / k / base:5.2f}")
        slope, intercept = np.polyfit([r[0] for r in rows], [r[2] for r in rows], 1)
        print(f"  per iteration = {1e3 * intercept:6.1f} ms + {1e3 * slope:6.1f} ms per demo"
              f" (least squares; linear if the points lie on it)")
        print(f"  per iteration per demo, {rows[-1][0]} demos / {rows[-2][0]} demos "
              f"{rows[-1][2] / rows[-1][0] / (rows[-2][2] / rows[-2][0]):5.2f}   (target for "
              f"{rows[-1][0]} / 2 demos: <= 1.2)")
        print("growth with samples per demo (4 demos, same K; CPU time):")
        base = None
        for n in ([250, 500, 1000] if args.quick else [250, 500, 1000, 2000]):
            _, c, r = time_em(*em_inputs(4, n), K, 1)
            per = c / r.iterations
            base = base or per / n
            print(f"  {n:5d} samples  {c:7.3f} s  {r.iterations:3d} it  per iteration {1e3 * per:7.1f} ms"
                  f"  per iteration per sample / 250-sample value {per / n / base:5.2f}")
    times = time_command(4, repeats)
    print("teleprim learn, 4 demo files x ~1500 samples x 3 DOFs (import, load, learn, write):")
    labels = {"cold": "cold (empty numba cache: compiles the kernels)",
              "warm": "warm (kernels from the cache; target <= 1 s wall on an idle machine)",
              "floor": "start-up floor (numpy, numba, first dispatch of one cached kernel)"}
    for key, (wall, cpu) in times.items():
        print(f"  wall {wall:6.3f} s   CPU {cpu:6.3f} s   {labels[key]}")
    print(f"  warm CPU / sklearn's CPU above {times['warm'][1] / c_sk:5.2f}")


if __name__ == "__main__":
    main()

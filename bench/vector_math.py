"""Speed of the vectorised logarithm and exponential (teleprim.numerics.vector_math), and of
the phase filter's update that uses them.

Run: ``python bench/vector_math.py [--repeats R]``

Printed, all measured in this run (least CPU time of ``R`` interleaved repeats):

- ``log_into``, ``log1p_into``, ``exp_into`` on 8400 doubles (the default filter's cells)
  against the same loop over ``math.log``/``math.log1p``/``math.exp`` in a numba kernel (the
  C library one element at a time, what the filter did before stop 26) and numpy's ufuncs,
  ns an element and the ratio to the scalar loop;
- one update of the default filter (``phase_filter_step``, 600 x 14 cells, one operator axis)
  on the beliefs of a replayed session, against its numpy reference
  (``teleprim.sharing.phase_filter.filter_step`` with ``filter_log_evidence``), and the
  largest relative difference of the two.
"""

from __future__ import annotations

import argparse
import functools
import math
import time

import numpy as np
from numba import njit

from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.numerics.compiled import FilterTables, phase_filter_step
from teleprim.numerics.vector_math import exp_into, log1p_into, log_into
from teleprim.sharing.phase_filter import filter_log_evidence, filter_step


@njit(cache=True)
def scalar_log(x, out):
    for i in range(x.shape[0]):
        out[i] = math.log(x[i])


@njit(cache=True)
def scalar_log1p(x, out):
    for i in range(x.shape[0]):
        out[i] = math.log1p(x[i])


@njit(cache=True)
def scalar_exp(x, out):
    for i in range(x.shape[0]):
        out[i] = math.exp(x[i])


def least(fn, repeats: int, number: int) -> float:
    best = math.inf
    for _ in range(repeats):
        c0 = time.process_time()
        for _ in range(number):
            fn()
        best = min(best, (time.process_time() - c0) / number)
    return best


def recorded_updates(n: int = 200):
    """The default filter's update inputs over a replayed agent-sync session (seed 0, y)."""
    import teleprim.sharing.phase_filter as pf
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    calls, original = [], pf.phase_filter_step

    def record(b, t, terms, x, v, uv, ue, out, work):
        original(b, t, terms, x, v, uv, ue, out, work)
        if len(calls) < n and ue:
            calls.append((b.copy(), t, terms, x.copy(), v.copy(), uv))

    ds = synthesize(5, seed=0)
    model = learn(ds.demos[:4], kind="rhythmic")
    op = ds.demos[4]
    pf.phase_filter_step = record
    try:
        run_session(model, "agent-sync", ds.rig, ReplayOperator(op, (op.t[-1] - op.t[0]) / 20.0), ("y",))
    finally:
        pf.phase_filter_step = original
    return calls


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    n = 8400
    rng = np.random.default_rng(0)
    out, scratch = np.empty(n), np.empty((2, n))
    cases = [("log", np.exp(rng.uniform(-30.0, 30.0, n)), log_into, scalar_log, np.log),
             ("log1p", np.exp(rng.uniform(-30.0, 5.0, n)), log1p_into, scalar_log1p, np.log1p),
             ("exp", rng.uniform(-50.0, 0.0, n), exp_into, scalar_exp, np.exp)]
    print(f"{n} doubles, least CPU time of {args.repeats}; ratio = the scalar loop's time / this one's")
    print(f"{'function':8s} {'vectorised':>12s} {'math.* loop':>12s} {'numpy':>10s} {'speed-up':>9s}")
    for name, x, vec, scalar, ufunc in cases:
        vec(x, out, scratch, n)
        scalar(x, out)
        tv = least(functools.partial(vec, x, out, scratch, n), args.repeats, 500)
        ts = least(functools.partial(scalar, x, out), args.repeats, 500)
        tn = least(functools.partial(ufunc, x), args.repeats, 500)
        print(f"{name:8s} {tv / n * 1e9:9.2f} ns {ts / n * 1e9:9.2f} ns {tn / n * 1e9:7.2f} ns {ts / tv:8.2f}x")
    calls = recorded_updates()
    G, R = calls[0][0].shape
    work = np.empty((7, G * R))
    res = np.empty((G, R))
    worst = 0.0
    for b, t, terms, x, v, uv in calls[:20]:
        phase_filter_step(b, t, terms, x, v, uv, True, res, work)
        f = FilterTables(*t)
        ev = filter_log_evidence(x, v if uv else None, f.mean, f.var, f.slope, f.paces, f.duration, f.pos_noise2,
                                 f.vel_floor2, f.vel_rel2, f.nu, f.measured, f.band_vel2, f.band_deviation,
                                 f.velocity_lag, f.circular)
        ref = filter_step(b, ev, f.weight, shifts=f.shifts, diffusion=f.diffusion, switch=f.switch,
                          pause_in=f.pause_in, pause_out=f.pause_out, resume=f.resume, circular=f.circular)
        big = ref > 1e-250
        worst = max(worst, float(np.max(np.abs(res[big] - ref[big]) / ref[big])))

    def kernel_all():
        for b, t, terms, x, v, uv in calls:
            phase_filter_step(b, t, terms, x, v, uv, True, res, work)

    def reference_all():
        for b, t, _terms, x, v, uv in calls[:20]:
            f = FilterTables(*t)
            ev = filter_log_evidence(x, v if uv else None, f.mean, f.var, f.slope, f.paces, f.duration, f.pos_noise2,
                                     f.vel_floor2, f.vel_rel2, f.nu, f.measured, f.band_vel2, f.band_deviation,
                                     f.velocity_lag, f.circular)
            filter_step(b, ev, f.weight, shifts=f.shifts, diffusion=f.diffusion, switch=f.switch,
                        pause_in=f.pause_in, pause_out=f.pause_out, resume=f.resume, circular=f.circular)

    tk = least(kernel_all, args.repeats, 1) / len(calls)
    tr = least(reference_all, args.repeats, 1) / 20
    print(f"filter update ({G} x {R} cells, {len(calls)} recorded): kernel {tk * 1e6:.1f} us, numpy reference "
          f"{tr * 1e6:.1f} us ({tr / tk:.1f}x); largest relative difference {worst:.1e}")


if __name__ == "__main__":
    main()

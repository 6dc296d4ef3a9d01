"""The paper's hard case: the EM against the DTW baselines on inconsistent demos.

Run: ``python bench/hardcase.py [--seeds 0-9] [--workers 2]``

For each seed, 4 demos of :func:`teleprim.data.synth_hard.synthesize_hard` (missed first
attempts beside a hole, skipped dwells, carrying heights that change from hole to hole,
overshoots and corrections; the generator's parameters were fixed before this benchmark was
first run) are learned by every method with the same K (the EM's rule) and scored by
:func:`teleprim.evaluation.compare.compare`, plus the ablation of ``bench/comparison.py``:
``dtw-retimed``, the EM's re-timed encoding on DTW's alignment (DTW on positions and
velocities), which separates what the alignment contributes from what the encoding does.
Columns as in ``bench/comparison.py``, and:

- ``retry %``: the alignment error (% of a cycle) on the samples of the demos' retries and
  corrections only, where the true progress is held while the peg moves;
- ``misses``/``skips``/``fixes``: per dataset, missed attempts, skipped dwells, overshoot
  corrections.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from comparison import dtw_retimed, seeds_arg

from teleprim.data.synth import Truth
from teleprim.data.synth_hard import synthesize_hard
from teleprim.evaluation.compare import alignment_errors, compare

METHODS = ("em", "dtw-gmr", "dtw-dmp", "dtw-retimed")
BASELINES = ("dtw-gmr", "dtw-dmp")


def retry_error(model, ds, truth) -> float:
    """Mean alignment error (% of a cycle) over the retry samples of the non-reference demos."""
    errs = []
    for j, e in enumerate(alignment_errors(model, ds.demos, truth)):
        if e is None:
            continue
        t = ds.demos[j].t
        mask = np.zeros(t.size, dtype=bool)
        for r in ds.retries[j]:
            mask |= (t >= r.t_start) & (t <= r.t_end)
        errs.append(e[mask])
    errs = np.concatenate(errs) if errs else np.zeros(0)
    return 100 * float(errs.mean()) if errs.size else float("nan")


def evaluate(seed: int) -> dict:
    ds = synthesize_hard(4, seed)
    truth = Truth(progress=list(ds.progress), times=[d.t for d in ds.demos], nominal=ds.nominal)
    c = compare(ds.demos, rig=ds.rig, truth=truth, seed=seed)
    rows = {m: dict(r.metrics) for m, r in c.results.items()}
    for m, r in c.results.items():
        rows[m]["retry_percent"] = retry_error(r.model, ds, truth)
    rows["dtw-retimed"] = dtw_retimed(c["em"].model, ds, truth)
    rows["dtw-retimed"]["retry_percent"] = float("nan")
    events = {"misses": int(sum(m.sum() for m in ds.missed)),
              "skips": sum(len(s) for s in ds.skipped),
              "fixes": sum(r.kind in ("correct", "settle") for rs in ds.retries for r in rs)}
    return {"seed": seed, "floor": c.settings["demo_mean_path_error"], "rows": rows,
            "events": events, "reference": c.settings["reference"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=seeds_arg, default=list(range(10)))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(evaluate, args.seeds))
    print(f"{'seed':>4s} {'method':12s} {'K':>3s} {'holes':>5s} {'coll':>4s} {'nominal':>8s} "
          f"{'demo mean':>9s} {'floor':>6s} {'align %':>7s} {'retry %':>7s} {'fit s':>6s}")
    wins = {"holes": 0, "nominal": 0, "demo mean": 0, "align": 0}
    totals = {m: {k: [] for k in ("nominal", "demo mean", "align", "retry", "ok")} for m in METHODS}
    for res in results:
        rows = res["rows"]
        ev = res["events"]
        print(f"seed {res['seed']}: reference {res['reference']}, {ev['misses']} misses, "
              f"{ev['skips']} skipped dwells, {ev['fixes']} corrections")
        for m in METHODS:
            r = rows[m]
            tot = totals[m]
            tot["nominal"].append(r["path_error_mean"])
            tot["demo mean"].append(r["demo_mean_error"])
            tot["align"].append(r["alignment_error_percent"])
            tot["retry"].append(r["retry_percent"])
            tot["ok"].append(r["holes_inserted"] == 4 and r["collisions"] == 0)
            print(f"{res['seed']:4d} {m:12s} {r['components']:3d} {r['holes_inserted']:5d} "
                  f"{r['collisions']:4d} {r['path_error_mean']:8.2f} {r['demo_mean_error']:9.2f} "
                  f"{res['floor']:6.2f} {r['alignment_error_percent']:7.2f} {r['retry_percent']:7.2f} "
                  f"{r['fit_seconds']:6.2f}")
        em = rows["em"]
        wins["holes"] += all(em["holes_inserted"] >= rows[b]["holes_inserted"] and
                             em["collisions"] <= rows[b]["collisions"] for b in BASELINES)
        wins["nominal"] += em["path_error_mean"] <= min(rows[b]["path_error_mean"] for b in BASELINES)
        wins["demo mean"] += em["demo_mean_error"] <= min(rows[b]["demo_mean_error"] for b in BASELINES)
        wins["align"] += em["alignment_error_percent"] <= min(rows[b]["alignment_error_percent"]
                                                              for b in BASELINES)
    n = len(results)
    print()
    print("EM at least as good as the better baseline: "
          + ", ".join(f"{k} {v}/{n}" for k, v in wins.items()))
    for m in METHODS:
        t = totals[m]
        print(f"{m:12s} 4 holes, no collision {sum(t['ok'])}/{n}; means over seeds: nominal "
              f"{np.mean(t['nominal']):.2f} mm, demo mean {np.mean(t['demo mean']):.2f} mm "
              f"(range {np.min(t['demo mean']):.2f}-{np.max(t['demo mean']):.2f}), alignment "
              f"{np.mean(t['align']):.2f} %, on retries "
              f"{np.nanmean(t['retry']) if m != 'dtw-retimed' else float('nan'):.2f} %")
    print(f"{'floor':12s} mean over seeds: nominal {np.mean([r['floor'] for r in results]):.2f} mm")


if __name__ == "__main__":
    main()

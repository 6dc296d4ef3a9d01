"""The Fig. 4 comparison across seeds: the EM against the DTW baselines on ``teleprim synth`` data.

Run: ``python bench/comparison.py [--seeds 0-9] [--workers 2]``

For each seed, 4 synthetic demos are learned by every method (the same K, the EM's rule)
and one autonomous cycle of each is scored as ``teleprim compare`` scores it, plus the EM
without re-timing its forcing terms (``em-own-time``, ``learn(..., retimed=False)``), so
that the effect of that step is measured in the same run, and an ablation that is not a
method of the paper, ``dtw-retimed``: the EM's re-timed encoding on DTW's alignment (DTW on
positions and velocities, as the EM's initial alignment sees them), which separates what the
alignment contributes from what the encoding does. Columns:

- ``holes`` / ``coll``: holes inserted (of 4) and collision episodes on the rig;
- ``nominal``: mean path error to the generator's nominal path (mm);
- ``demo mean``: mean distance to the demos' own mean path, every demo sampled at equal true
  progress (mm; what a learner could at best reproduce, see
  :func:`teleprim.evaluation.compare.demo_mean_path`);
- ``floor``: the nominal path error of that demo mean itself, per seed;
- ``align %``: mean alignment error of the non-reference demos, % of a cycle.

The tally counts, per measure, the seeds where the EM is at least as good as the better
baseline.
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from teleprim.data.synth import Truth, synthesize
from teleprim.evaluation.compare import (
    alignment_errors,
    compare,
    demo_mean_path,
    path_error,
)
from teleprim.learning.baselines import dtw_align, fit_aligned_gmm
from teleprim.learning.features import prepare, retime
from teleprim.learning.learn import regularization
from teleprim.task.rig import evaluate_path

METHODS = ("em", "em-own-time", "dtw-gmr", "dtw-dmp", "dtw-retimed")
BASELINES = ("dtw-gmr", "dtw-dmp")


def seeds_arg(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def dtw_retimed(em, ds, truth) -> dict:
    """The EM's model with its GMM refitted on demos re-timed by DTW's alignment instead."""
    tr = em.training
    training = prepare(ds.demos, em.kind, tr.n_samples, tr.reference, tr.settings.window,
                       em.alpha_x, em.beta_x)
    progress = dtw_align(training.alignment_features, training.reference)
    u = np.linspace(0.0, 1.0, tr.n_samples)
    reg = regularization(training.observed, em.phase)
    gmm, _, _ = fit_aligned_gmm(retime(training, progress), [u] * len(ds.demos), training.reference,
                                em.phase, tr.components, reg, max_iter=tr.settings.max_iter,
                                tol=tr.settings.tol)
    model = dataclasses.replace(em, gmm=gmm, training=dataclasses.replace(tr, progress=[p.tolist() for p in progress]))
    X = model.reproduce().X
    rep = evaluate_path(ds.rig, model.names, X)
    errs = [e.mean() for e in alignment_errors(model, ds.demos, truth) if e is not None]
    return {"components": tr.components, "holes_inserted": rep.n_inserted, "collisions": rep.collisions,
            "path_error_mean": path_error(X, truth.nominal[:, 1:])["mean"],
            "demo_mean_error": path_error(X, demo_mean_path(ds.demos, truth))["mean"],
            "alignment_error_percent": 100 * float(np.mean(errs)), "fit_seconds": float("nan")}


def evaluate(seed: int) -> dict:
    ds = synthesize(4, seed)
    truth = Truth(progress=list(ds.progress), times=[d.t for d in ds.demos], nominal=ds.nominal)
    c = compare(ds.demos, rig=ds.rig, truth=truth, seed=seed)
    own = compare(ds.demos, rig=ds.rig, truth=truth, seed=seed, methods=("em",), retimed=False,
                  components=c.settings["components"])
    rows = {m: r.metrics for m, r in c.results.items()}
    rows["em-own-time"] = own["em"].metrics
    rows["dtw-retimed"] = dtw_retimed(c["em"].model, ds, truth)
    return {"seed": seed, "floor": c.settings["demo_mean_path_error"], "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=seeds_arg, default=list(range(10)))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"{'seed':>4s} {'method':12s} {'K':>3s} {'holes':>5s} {'coll':>4s} {'nominal':>8s} "
          f"{'demo mean':>9s} {'floor':>6s} {'align %':>7s} {'fit s':>6s}")
    wins = {"holes": 0, "nominal": 0, "demo mean": 0}
    totals = {m: {"nominal": [], "demo mean": []} for m in METHODS}
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(evaluate, args.seeds))
    for res in results:
        rows = res["rows"]
        for m in METHODS:
            r = rows[m]
            totals[m]["nominal"].append(r["path_error_mean"])
            totals[m]["demo mean"].append(r["demo_mean_error"])
            print(f"{res['seed']:4d} {m:12s} {r['components']:3d} {r['holes_inserted']:5d} "
                  f"{r['collisions']:4d} {r['path_error_mean']:8.2f} {r['demo_mean_error']:9.2f} "
                  f"{res['floor']:6.2f} {r['alignment_error_percent']:7.2f} {r['fit_seconds']:6.2f}")
        em = rows["em"]
        wins["holes"] += all(em["holes_inserted"] >= rows[b]["holes_inserted"] and
                             em["collisions"] <= rows[b]["collisions"] for b in BASELINES)
        wins["nominal"] += em["path_error_mean"] <= min(rows[b]["path_error_mean"] for b in BASELINES)
        wins["demo mean"] += em["demo_mean_error"] <= min(rows[b]["demo_mean_error"] for b in BASELINES)
    n = len(results)
    print()
    print("EM at least as good as the better baseline: "
          + ", ".join(f"{k} {v}/{n}" for k, v in wins.items()))
    for m in METHODS:
        print(f"{m:12s} mean over seeds: nominal {np.mean(totals[m]['nominal']):.2f} mm, "
              f"demo mean {np.mean(totals[m]['demo mean']):.2f} mm")
    print(f"{'floor':12s} mean over seeds: nominal {np.mean([r['floor'] for r in results]):.2f} mm")


if __name__ == "__main__":
    main()

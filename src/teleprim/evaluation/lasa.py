"""Learning on real human motion: the LASA handwriting shapes, scored against the demos' floor.

For one shape and one re-timing seed (:func:`teleprim.data.lasa.lasa_dataset`), every method
learns a discrete primitive from the same asynchronous demos and is reproduced twice from
the demos' mean start: with the demos' mean goal given, and from the start alone. Scores,
all as fractions of the shape's extent (the largest side of the demos' bounding box):

- **end error**: distance of the rollout's last point to the demos' mean goal;
- **Chamfer distance to the demos' mean shape**: the symmetric mean closest-point distance
  (:func:`teleprim.evaluation.compare.path_error`, both paths re-sampled by arc length)
  between the reproduction (start and goal given) and the demos averaged at equal true
  progress (:func:`teleprim.data.lasa.mean_shape`).

Two floors, from the same demos: the **DTW average** (each demo aligned to the reference
demo by DTW on standardised positions, sampled on the reference's clock and averaged), and
the **median single demo** (the median over the demos of each demo's own Chamfer distance
to the mean shape).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teleprim.data.lasa import LasaDataset, lasa_dataset
from teleprim.errors import TeleprimError
from teleprim.evaluation.compare import path_error
from teleprim.learning.baselines import dtw_align
from teleprim.learning.features import TrainingSet, choose_reference, prepare, retime
from teleprim.learning.learn import learn
from teleprim.learning.model import METHODS, Primitive
from teleprim.numerics.series import at_progress, interp_columns

#: Samples per demo of the DTW average (as ``learn`` re-samples).
N_SAMPLES = 1000


def chamfer(X: np.ndarray, Y: np.ndarray) -> float:
    """Symmetric mean closest-point distance between two paths (arc-length weighted).

    Parameters
    ----------
    X, Y : array, shape (n, D) and (m, D)
    """
    return float(path_error(X, Y)["mean"])


def dtw_average(demos: Sequence, reference: int | None = None, n: int = N_SAMPLES) -> np.ndarray:
    """The demos aligned to the reference by DTW on standardised positions and averaged.

    Each demo is re-sampled to ``n`` samples over its duration; DTW
    (:func:`teleprim.learning.baselines.dtw_align`) gives every sample its progress on the
    reference's clock; each demo is then sampled at the reference's ``n`` evenly spaced
    progress values (a stretch matched to one reference sample counts once) and the demos
    are averaged. Reference: the demo of least normalised jerk, as ``learn`` chooses.

    Returns
    -------
    array, shape (n, n_dofs)
    """
    if reference is None:
        reference = choose_reference(demos)
    X = [interp_columns(np.linspace(d.t[0], d.t[-1], n), d.t, d.X) for d in demos]
    progress = dtw_align(X, reference)
    u = np.linspace(0.0, 1.0, n)
    return np.mean([at_progress(u, p, x) for x, p in zip(X, progress)], axis=0)


def retimed_demos(model: Primitive, demos: Sequence) -> tuple[TrainingSet, list[np.ndarray]]:
    """The demos prepared as ``learn`` prepares them, and re-timed by a learned model's
    alignment onto its clock.

    Each demo's observed variables sampled where its estimated progress
    (``model.training.progress``) crosses the model's clock
    (:func:`teleprim.learning.features.retime`).

    Parameters
    ----------
    model : Primitive
        Learned from ``demos`` (discrete, re-timed).
    demos : sequence of Demo
        The demos it was learned from, in the same order.

    Returns
    -------
    training : TrainingSet
        The prepared demos (:func:`teleprim.learning.features.prepare`).
    retimed : list of array, each shape (n_samples, d)
        Per demo, its observed variables (forcing terms, then positions) on the model's clock.
    """
    tr = model.training
    if tr.progress is None or tr.clock is None or tr.n_samples is None:
        raise TeleprimError("re-timing the demos needs a discrete model learned with re-timing "
                            "(its training record has no progress or clock)")
    u = np.linspace(0.0, 1.0, tr.n_samples)
    clock = np.asarray(tr.clock)
    P = prepare(demos, model.kind, tr.n_samples, reference=tr.reference)
    return P, retime(P, [np.interp(np.asarray(q), u, clock) for q in tr.progress])


def retimed_mean(model: Primitive, demos: Sequence) -> np.ndarray:
    """The demos re-timed by a learned model's alignment onto its clock
    (:func:`retimed_demos`), and their positions averaged sample by sample.

    What the learner's alignment alone makes of the demos, before any GMM: a good alignment
    gives the demos' mean shape; a stretch the alignment stalls on shows as a kink.

    Returns
    -------
    array, shape (n_samples, n_dofs)
    """
    _, R = retimed_demos(model, demos)
    return np.mean([r[:, model.n_dofs:] for r in R], axis=0)


@dataclass
class ShapeResult:
    """One shape and seed: every method's scores and the floors (fractions of the extent).

    Attributes
    ----------
    shape : str
    seed : int
    extent : float
    start, goal : array, shape (2,)
        The demos' mean start and mean goal.
    mean : array, shape (m, 2)
        The demos' mean shape.
    methods : dict
        Per method: ``end_error`` (start and goal given), ``end_error_start_only``,
        ``chamfer``, ``fit_seconds``, ``components``.
    floors : dict
        ``dtw_average`` and ``median_demo`` Chamfer distances, ``dtw_average_seconds``.
    paths : dict
        Per method, the reproduction (start and goal given), array shape (n, 2); also
        ``"dtw_average"``.
    """

    shape: str
    seed: int
    extent: float
    start: np.ndarray
    goal: np.ndarray
    mean: np.ndarray
    methods: dict[str, dict[str, float]] = field(default_factory=dict)
    floors: dict[str, float] = field(default_factory=dict)
    paths: dict[str, np.ndarray] = field(default_factory=dict)
    dataset: LasaDataset | None = None

    def to_json(self) -> dict[str, Any]:
        return {"shape": self.shape, "seed": self.seed, "extent": self.extent,
                "methods": self.methods, "floors": self.floors}


def score(model: Primitive, ds: LasaDataset, start: np.ndarray, goal: np.ndarray, mean: np.ndarray,
          ) -> tuple[dict[str, float], np.ndarray]:
    """End errors and Chamfer distance of one learned model (fractions of the extent)."""
    ext = ds.extent
    r_goal = model.reproduce(start=start, goal=goal)
    r_start = model.reproduce(start=start)
    return {
        "end_error": float(np.linalg.norm(r_goal.X[-1] - goal) / ext),
        "end_error_start_only": float(np.linalg.norm(r_start.X[-1] - goal) / ext),
        "chamfer": chamfer(r_goal.X, mean) / ext,
    }, r_goal.X


def evaluate_shape(shape: str, seed: int = 0, methods: Sequence[str] = METHODS,
                   n_demos: int | None = None, **learn_kwargs: Any) -> ShapeResult:
    """Learn ``shape`` (re-timed with ``seed``) with every method and score it.

    ``learn_kwargs`` go to :func:`teleprim.learning.learn.learn` (e.g. ``components``,
    ``alpha_x``, ``window``).
    """
    ds = lasa_dataset(shape, n_demos=n_demos, seed=seed)
    start = np.mean([d.X[0] for d in ds.demos], axis=0)
    goal = np.mean([d.X[-1] for d in ds.demos], axis=0)
    mean = ds.mean_shape()
    ext = ds.extent
    res = ShapeResult(shape, seed, ext, start, goal, mean, dataset=ds)
    for m in methods:
        model = learn(ds.demos, kind="discrete", method=m, seed=seed, **learn_kwargs)
        scores, X = score(model, ds, start, goal, mean)
        scores["fit_seconds"] = float(model.training.recorded("fit_seconds"))
        scores["components"] = int(model.training.recorded("components"))
        res.methods[m] = scores
        res.paths[m] = X
    t0 = time.perf_counter()
    avg = dtw_average(ds.demos)
    res.floors["dtw_average_seconds"] = time.perf_counter() - t0
    res.floors["dtw_average"] = chamfer(avg, mean) / ext
    res.floors["median_demo"] = float(np.median([chamfer(d.X, mean) for d in ds.demos])) / ext
    res.paths["dtw_average"] = avg
    return res


def meets_targets(res: ShapeResult, method: str) -> dict[str, bool]:
    """The issue's per-pair targets for one method: end error ≤ 1 % of the extent (goal
    given and start alone), Chamfer ≤ 2× the DTW average's and ≤ the median demo's."""
    m = res.methods[method]
    return {
        "end": m["end_error"] <= 0.01 and m["end_error_start_only"] <= 0.01,
        "vs_dtw_average": m["chamfer"] <= 2.0 * res.floors["dtw_average"],
        "vs_median_demo": m["chamfer"] <= res.floors["median_demo"],
    }


__all__ = ["ShapeResult", "chamfer", "dtw_average", "evaluate_shape", "meets_targets", "retimed_demos", "retimed_mean",
           "score"]

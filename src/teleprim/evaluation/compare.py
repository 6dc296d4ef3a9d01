"""The paper's comparison (Sec. 2.4, Fig. 4): the asynchronous EM against two DTW baselines.

Every method learns from the same demonstrations with the same number of GMM components K
(the EM's default rule, :func:`teleprim.learning.learn.default_components`, unless K is
given), is reproduced autonomously from the reference demo's start, and is scored on:

- task success with a rig (:func:`teleprim.task.rig.evaluate_path`): holes inserted, their
  order, holes missed, collision episodes;
- with ground truth (:func:`teleprim.data.synth.load_truth`): the reproduced path's distance
  to the true nominal path (:func:`path_error`), its distance to the demos' own mean path
  (:func:`demo_mean_path`), and the estimated alignment of the demos against the true one
  (:func:`teleprim.evaluation.metrics.alignment_error`, a fraction of a cycle);
- cost: fit time, EM iterations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from teleprim import io as tio
from teleprim.data.demos import Demo, check_same_dofs
from teleprim.data.synth import Truth
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.evaluation.metrics import alignment_error
from teleprim.learning.model import METHODS, Primitive
from teleprim.learning.reproduce import Rollout
from teleprim.numerics.series import at_progress
from teleprim.task.rig import PathReport, Rig, evaluate_path

#: Names of the nominal path's position columns in a :class:`~teleprim.data.synth.Truth`.
NOMINAL_DOFS = ("x", "y", "z")
#: Default resampling step of :func:`path_error`, as a fraction of the paths' bounding-box
#: diagonal.
PATH_STEP = 5e-4
#: Human-readable method names, for tables and figures.
LABELS = {"em": "EM (asynchronous)", "dtw-gmr": "DTW + GMM/GMR", "dtw-dmp": "DTW + DMP"}


# --- path error --------------------------------------------------------------------------
def _densify(P: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points evenly spaced by arc length (at most ``step`` apart) along the polyline ``P``.

    Returns the points and their arc-length weights (each point stands for an equal share of
    the path's length). A path without length (a single point, or standing still) is returned
    as is, its samples weighted equally.
    """
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1) if len(P) > 1 else np.zeros(0)
    length = float(seg.sum())
    if length <= 0 or not step > 0:
        return P, np.full(len(P), 1.0 / len(P))
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(min(max(math.ceil(length / step) + 1, 2), 200_000))
    s = np.linspace(0.0, length, n)
    # np.interp needs strictly increasing abscissae: drop zero-length steps.
    keep = np.concatenate([[True], seg > 0])
    Q = np.column_stack([np.interp(s, arc[keep], P[keep, d]) for d in range(P.shape[1])])
    return Q, np.full(n, 1.0 / n)


def _to_polyline(Q: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Distance of each point of ``Q`` to the polyline through the (dense) points ``P``.

    The nearest vertex comes from a KD-tree; the distance is then refined to the two
    polyline segments that meet there, so it does not depend on where the vertices fall.
    """
    d, i = cKDTree(P).query(Q)
    if len(P) < 2:
        return d
    best = d
    for j in (i - 1, i):
        ok = (j >= 0) & (j < len(P) - 1)
        j = np.clip(j, 0, len(P) - 2)
        a, b = P[j], P[j + 1]
        ab = b - a
        den = np.einsum("ij,ij->i", ab, ab)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(den > 0, np.einsum("ij,ij->i", Q - a, ab) / den, 0.0)
        f = np.clip(np.nan_to_num(f), 0.0, 1.0)
        dist = np.linalg.norm(Q - (a + f[:, None] * ab), axis=1)
        best = np.where(ok, np.minimum(best, dist), best)
    return best


def path_error(X: np.ndarray, nominal_xyz: np.ndarray, step: float | None = None) -> dict[str, float]:
    """Symmetric closest-point distance between a reproduced path and the true nominal path.

    Both paths are re-sampled evenly by arc length first (``step`` apart), so that the means
    are over the paths' length, not over time: a pause does not weigh more than a motion,
    and the sampling density of either path does not bias the distances. Distances are to
    the other path as a polyline (closest vertex from a ``cKDTree``, refined to the segments
    meeting there), not merely to its samples.

    Parameters
    ----------
    X : array, shape (n, D)
        Reproduced positions.
    nominal_xyz : array, shape (m, D)
        The true path, same columns as ``X``.
    step : float, optional
        Resampling step, in the data's units; default ``PATH_STEP`` × the bounding-box
        diagonal of both paths.

    Returns
    -------
    dict
        ``mean``: the average of the mean distance from ``X`` to the nominal path and the mean
        distance from the nominal path to ``X``; ``max``: the Hausdorff distance (largest of
        both directed maxima); ``to_nominal_mean``, ``from_nominal_mean``: the two directed
        means. Units of the data.
    """
    X = np.asarray(X, dtype=float)
    N = np.asarray(nominal_xyz, dtype=float)
    if X.ndim != 2 or N.ndim != 2 or X.shape[1] != N.shape[1]:
        raise TeleprimError(f"path_error: paths must be (n, D) and (m, D) arrays, got shapes "
                            f"{X.shape} and {N.shape}")
    if len(X) == 0 or len(N) == 0:
        raise TeleprimError("path_error: a path has no samples")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(N))):
        raise TeleprimError("path_error: a path holds non-finite values (NaN or inf)")
    if step is None:
        both = np.vstack([X, N])
        step = PATH_STEP * float(np.linalg.norm(np.ptp(both, axis=0)))
    Xd, wx = _densify(X, step)
    Nd, wn = _densify(N, step)
    d_xn = _to_polyline(Xd, Nd)
    d_nx = _to_polyline(Nd, Xd)
    to_nom, from_nom = float(np.dot(wx, d_xn)), float(np.dot(wn, d_nx))
    return {
        "mean": 0.5 * (to_nom + from_nom),
        "max": float(max(d_xn.max(), d_nx.max())),
        "to_nominal_mean": to_nom,
        "from_nominal_mean": from_nom,
    }


def demo_mean_path(demos: Sequence[Demo], truth: Truth, dofs: Sequence[str] = NOMINAL_DOFS) -> np.ndarray:
    """The demos' mean path, every demo sampled at equal true progress.

    For each progress ``u`` of the nominal path, each demo's position where its true progress
    first reaches ``u`` (a hesitation counts once), averaged over the demos. This is the
    path a learner that aligned the demos perfectly and averaged them would draw, so it
    separates two parts of the error against the nominal path: the demos' own deviation
    from it (travel heights, depths, aiming drawn per demo — no learner sees the nominal
    path) and the learner's.

    Parameters
    ----------
    demos : sequence of Demo
        In the order of ``truth``'s progress files.
    truth : Truth
    dofs : sequence of str
        DOFs to take, in this order.

    Returns
    -------
    array, shape (m, len(dofs))
        At the nominal path's progress grid.
    """
    u = truth.nominal[:, 0]
    paths = []
    for d, p in zip(demos, truth.progress):
        cols = [d.names.index(n) for n in dofs]
        paths.append(at_progress(u, p, d.X[:, cols]))
    return np.mean(paths, axis=0)


# --- the comparison ----------------------------------------------------------------------
@dataclass
class MethodResult:
    """One method's outcome.

    Attributes
    ----------
    method : str
    model : Primitive
    rollout : Rollout
        The autonomous reproduction (one cycle for a rhythmic task) from the reference start.
    metrics : dict
        Plain JSON types; see :func:`compare` for the keys.
    report : PathReport or None
        The rig evaluation, if a rig was given.
    """

    method: str
    model: Primitive
    rollout: Rollout
    metrics: dict[str, Any]
    report: PathReport | None = None

    @property
    def label(self) -> str:
        return LABELS.get(self.method, self.method)


@dataclass
class Comparison:
    """Results of :func:`compare`, per method in the order they were run.

    Attributes
    ----------
    results : dict of str to MethodResult
        Keyed by method name (``"em"``, ``"dtw-gmr"``, ``"dtw-dmp"``).
    settings : dict
        ``components`` (the K used by every method), ``components_rule``, ``kind``, ``seed``,
        ``n_demos``, ``sources``, ``reference``, ``rig``, ``truth`` (whether they were used).
    """

    results: dict[str, MethodResult]
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def methods(self) -> list[str]:
        return list(self.results)

    def __getitem__(self, method: str) -> MethodResult:
        return self.results[method]


def _check_truth(demos: Sequence[Demo], truth: Truth) -> None:
    if len(truth.progress) != len(demos):
        raise TeleprimError(f"ground truth has progress for {len(truth.progress)} demos, "
                            f"but {len(demos)} demos were given (all of them, in order, are needed)")
    for j, (d, t) in enumerate(zip(demos, truth.times)):
        if t.shape != d.t.shape or not np.allclose(t, d.t, rtol=0, atol=1e-6 * max(1.0, abs(d.t[-1]))):
            raise TeleprimError(f"{d.source}: its times do not match ground-truth progress file "
                                f"{j:02d} (give the demos in the order of the truth files)")
    if truth.nominal.ndim != 2 or truth.nominal.shape[1] != 1 + len(NOMINAL_DOFS):
        raise TeleprimError("ground truth: the nominal path must have columns u, x, y, z")


def _dof_columns(model: Primitive, names: Sequence[str], what: str) -> list[int]:
    missing = [n for n in names if n not in model.names]
    if missing:
        raise TeleprimError(f"{what} needs DOFs {', '.join(names)}; the demos have "
                            f"{', '.join(model.names)}")
    return [model.names.index(n) for n in names]


def alignment_errors(model: Primitive, demos: Sequence[Demo], truth: Truth) -> list[np.ndarray | None]:
    """Per demo, the alignment error of each of its samples (fraction of a cycle).

    ``None`` for the reference demo (it defines the clock). The reference's true progress is
    taken at the re-sampled times the learning worked on, where its normalised clock is
    defined; every other demo is scored at its own sample times.
    """
    from teleprim.learning.phases import demo_progress

    tr = model.training
    ref = int(tr.recorded("reference"))
    t_ref = np.asarray(tr.recorded("times")[ref], dtype=float)
    p_ref = np.interp(t_ref, truth.times[ref], truth.progress[ref])
    out: list[np.ndarray | None] = []
    for j, d in enumerate(demos):
        if j == ref:
            out.append(None)
            continue
        est = demo_progress(model, j, d.t)
        out.append(alignment_error(p_ref, truth.progress[j], est, truth.nominal,
                                   circular=model.phase.circular))
    return out


def _metrics(model: Primitive, roll: Rollout, demos: Sequence[Demo], rig: Rig | None,
             truth: Truth | None, mean_path: np.ndarray | None
             ) -> tuple[dict[str, Any], PathReport | None]:
    tr = model.training
    m: dict[str, Any] = {
        "fit_seconds": float(tr.recorded("fit_seconds")),
        "components": int(tr.recorded("components")),
        "iterations": int(tr.recorded("iterations")),
        "reference": int(tr.recorded("reference")),
    }
    report = None
    if rig is not None:
        report = evaluate_path(rig, model.names, roll.X, roll.t)
        m["holes_inserted"] = int(report.n_inserted)
        m["holes_order"] = [int(h) for h in report.holes_inserted]
        m["missed_holes"] = [int(h) for h in report.missed_holes]
        m["collisions"] = int(report.collisions)
        m["n_holes"] = int(rig.n_holes)
    if truth is not None:
        assert mean_path is not None  # compare() computes it whenever truth is given
        cols = _dof_columns(model, NOMINAL_DOFS, "the path error against the nominal path")
        pe = path_error(roll.X[:, cols], truth.nominal[:, 1:])
        m["path_error_mean"] = pe["mean"]
        m["path_error_max"] = pe["max"]
        m["demo_mean_error"] = path_error(roll.X[:, cols], mean_path)["mean"]
        errs = alignment_errors(model, demos, truth)
        per = [None if e is None else float(e.mean()) for e in errs]
        scored = [p for p in per if p is not None]
        mean = float(np.mean(scored)) if scored else float("nan")
        m["alignment_error_mean"] = mean
        m["alignment_error_percent"] = 100.0 * mean
        m["alignment_error_per_demo"] = per
    return m, report


def compare(
    demos: Sequence[Demo],
    kind: str = "rhythmic",
    rig: Rig | None = None,
    truth: Truth | None = None,
    components: int | None = None,
    seed: int = 0,
    methods: Sequence[str] = METHODS,
    **learn_options: Any,
) -> Comparison:
    """Learn with each method, reproduce, and score.

    Parameters
    ----------
    demos : sequence of Demo
    kind : {"rhythmic", "discrete"}
    rig : Rig, optional
        Scores task success of each reproduction.
    truth : Truth, optional
        Ground truth of synthetic data (:func:`teleprim.data.synth.load_truth`), with one
        progress file per demo, in the same order as ``demos``.
    components : int, optional
        K for every method. Default: the EM's rule on the reference demo (the EM is learned
        first and its K passed to the baselines), so every method has the same capacity.
    seed : int
    methods : sequence of str
        Any of ``"em"``, ``"dtw-gmr"``, ``"dtw-dmp"``.
    **learn_options
        Passed to :func:`teleprim.learning.learn.learn` (``n_samples``, ``max_iter``, ...).

    Returns
    -------
    Comparison
        Per method, ``metrics`` has ``fit_seconds``, ``components``, ``iterations``,
        ``reference``; with a rig also ``holes_inserted`` (count), ``holes_order``,
        ``missed_holes``, ``collisions``, ``n_holes``; with truth also ``path_error_mean``,
        ``path_error_max`` (data units), ``demo_mean_error`` (mean distance to
        :func:`demo_mean_path`, data units), ``alignment_error_mean`` (fraction of a cycle, mean
        over the non-reference demos), ``alignment_error_percent`` and
        ``alignment_error_per_demo`` (``None`` for the reference).

    Raises
    ------
    TeleprimError
        On bad demos or options, or a truth that does not match the demos.
    """
    from teleprim.learning.learn import learn

    demos = list(demos)
    methods = list(dict.fromkeys(methods))
    if not methods:
        raise TeleprimError("compare needs at least one method")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise TeleprimError(f"unknown method(s) {', '.join(map(repr, unknown))}; "
                            f"choose from {', '.join(METHODS)}")
    if len(demos) < 2:
        raise TeleprimError(f"comparing needs at least two demonstrations, got {len(demos)}")
    check_same_dofs(demos)
    if truth is not None:
        _check_truth(demos, truth)
    if rig is not None:
        # Fail before the slow part if the rig's axes are not among the DOFs.
        names = demos[0].names
        missing = [a for a in (*rig.plane_axes, rig.insert_axis) if a not in names]
        if missing:
            raise TeleprimError(f"rig axes {', '.join(missing)} are not DOFs of the demos "
                                f"({', '.join(names)})")
    if truth is not None:
        missing = [a for a in NOMINAL_DOFS if a not in demos[0].names]
        if missing:
            raise TeleprimError(f"ground truth needs DOFs x, y, z; the demos have "
                                f"{', '.join(demos[0].names)}")
    # The first fit chooses K, when not given, by the EM's rule (learn's default, the same
    # for every method); every method then uses that K.
    K = components
    rule = "given"
    models: dict[str, Primitive] = {}
    for method in methods:
        model = learn(demos, kind=kind, method=method, components=K, seed=seed, **learn_options)
        if K is None:
            K = int(model.training.recorded("components"))
            rule = f"EM default rule ({model.training.components_rule})"
        models[method] = model
    mean_path = demo_mean_path(demos, truth) if truth is not None else None
    results: dict[str, MethodResult] = {}
    for method in methods:
        model = models[method]
        roll = model.reproduce()
        metrics, report = _metrics(model, roll, demos, rig, truth, mean_path)
        results[method] = MethodResult(method, model, roll, metrics, report)
    first = models[methods[0]]
    assert K is not None  # given, or chosen by the first fit
    settings = {
        "components": int(K),
        "components_rule": rule,
        "kind": kind,
        "seed": int(seed),
        "n_demos": len(demos),
        "sources": [d.source for d in demos],
        "dofs": list(first.names),
        "reference": int(first.training.recorded("reference")),
        "rig": rig is not None,
        "truth": truth is not None,
        "methods": methods,
    }
    if rig is not None:
        settings["units"] = rig.units
    if truth is not None:
        # Context for the reproductions' path errors: how far the demos themselves are from
        # the nominal path (their own spatial variation: travel heights, depths, aiming).
        cols = [demos[0].names.index(n) for n in NOMINAL_DOFS]
        settings["demo_path_error_mean"] = [path_error(d.X[:, cols], truth.nominal[:, 1:])["mean"]
                                            for d in demos]
        # The floor of path_error_mean: a reproduction of the demos' mean is this far away.
        assert mean_path is not None  # computed above whenever truth is given
        settings["demo_mean_path_error"] = path_error(mean_path, truth.nominal[:, 1:])["mean"]
    return Comparison(results=results, settings=settings)


# --- output ------------------------------------------------------------------------------
def to_json_dict(comparison: Comparison) -> dict[str, Any]:
    """The comparison as plain JSON types: ``settings`` and one entry of metrics per method.

    Non-finite numbers become ``None`` (strict JSON).
    """
    out: dict[str, Any] = {"settings": tio.json_ready(comparison.settings)}
    for method, res in comparison.results.items():
        out[method] = tio.json_ready(res.metrics)
    return out


#: Columns of :func:`metrics_table`: header, metrics key, format.
TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("K", "components", "d"),
    ("iterations", "iterations", "d"),
    ("fit time (s)", "fit_seconds", ".2f"),
    ("holes inserted", "holes_inserted", "d"),
    ("hole order", "holes_order", "list"),
    ("missed holes", "missed_holes", "list"),
    ("collisions", "collisions", "d"),
    ("path error mean", "path_error_mean", ".3f"),
    ("path error max", "path_error_max", ".3f"),
    ("distance to demo mean", "demo_mean_error", ".3f"),
    ("alignment error (% of cycle)", "alignment_error_percent", ".3f"),
)


def _cell(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if fmt == "list":
        return " ".join(str(int(v)) for v in value) if value else "none"
    return format(value, fmt)


def metrics_table(comparison: Comparison) -> str:
    """A Markdown table, one row per method; columns only for the metrics that were computed.

    Path errors are in the data's units (``settings["units"]`` when a rig gave them).
    """
    present = [c for c in TABLE_COLUMNS
               if any(c[1] in r.metrics for r in comparison.results.values())]
    units = comparison.settings.get("units")
    headers = ["method"] + [f"{h} ({units})" if units and (k.startswith("path_error") or k == "demo_mean_error") else h
                            for h, k, _ in present]
    lines = ["| " + " | ".join(headers) + " |",
             "|" + "|".join([" --- "] + [" ---: "] * len(present)) + "|"]
    for method, res in comparison.results.items():
        cells = [method] + [_cell(res.metrics.get(k), f) for _, k, f in present]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parse_metrics_table(text: str) -> dict[str, dict[str, str]]:
    """Read a :func:`metrics_table` back: per method, header → cell text."""
    rows = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("|")]
    if len(rows) < 2:
        raise ArgumentError("not a metrics table")

    def cells(line: str) -> list[str]:
        return [c.strip() for c in line.strip().strip("|").split("|")]

    header = cells(rows[0])
    return {c[0]: dict(zip(header[1:], c[1:])) for c in map(cells, rows[2:])}


__all__ = [
    "LABELS",
    "Comparison",
    "MethodResult",
    "alignment_errors",
    "compare",
    "demo_mean_path",
    "metrics_table",
    "parse_metrics_table",
    "path_error",
    "to_json_dict",
]

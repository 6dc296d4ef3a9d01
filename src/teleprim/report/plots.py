"""Figures like the paper's: the Fig. 4 comparison, estimated phases, the EM objective.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas, never through
``pyplot``: importing this module changes no global backend and keeps no figure alive.
Colours are Okabe–Ito (colour-blind safe). Every ``plot_*`` function writes a PNG atomically
(a temporary file in the target's folder, then ``os.replace``) and returns its path;
:func:`comparison_files` renders the whole ``teleprim compare`` output in memory first so
that :func:`teleprim.io.write_all` can write it as a group.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from teleprim import io as tio
from teleprim.data.demos import Demo
from teleprim.errors import TeleprimError
from teleprim.numerics.constants import TWO_PI

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d.axes3d import Axes3D
    from numpy.typing import ArrayLike

    from teleprim.learning.model import Primitive

#: Okabe–Ito palette.
OKABE_ITO = {
    "black": "#000000", "orange": "#E69F00", "sky blue": "#56B4E9", "bluish green": "#009E73",
    "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00", "reddish purple": "#CC79A7",
}
METHOD_COLOURS = {"em": "#0072B2", "dtw-gmr": "#D55E00", "dtw-dmp": "#009E73"}
DEMO_COLOURS = ("#E69F00", "#56B4E9", "#CC79A7", "#000000", "#009E73", "#D55E00", "#0072B2", "#F0E442")
CONTEXT_GREY = "#BBBBBB"
DPI = 120

PathLike = str | os.PathLike[str]


# --- files -------------------------------------------------------------------------------
def render_png(fig: Figure, dpi: int = DPI) -> bytes:
    """The figure as PNG bytes."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _write_png(fig: Figure, path: PathLike) -> Path:
    path = Path(path)
    tio.write_all([(path, render_png(fig))])
    return path


# --- helpers -----------------------------------------------------------------------------
def _units(units: str | None, model: Primitive | None = None, rig: Any = None) -> str:
    """Explicit units, else the model's (if it says), else the rig's, else mm."""
    if units:
        return units
    mu = getattr(model, "units", None)
    if mu and mu != "as recorded":
        return str(mu)
    if rig is not None and getattr(rig, "units", None):
        return str(rig.units)
    return "mm"


def _demo_label(demo: Demo, j: int) -> str:
    name = Path(demo.source).stem if demo.source and not demo.source.startswith("<") else ""
    return name or f"demo {j}"


def _axes_of(names: Sequence[str], rig: Any = None) -> tuple[int, int, int] | None:
    """DOF indices (plane a, plane b, vertical) of the 3-D view; None for fewer than 3 DOFs.

    With a rig its plane axes and insertion axis; else x, z, y when those exist (the
    synthetic task's convention: y is the insertion axis); else the first three DOFs.
    """
    names = list(names)
    if rig is not None and all(a in names for a in (*rig.plane_axes, rig.insert_axis)):
        return (names.index(rig.plane_axes[0]), names.index(rig.plane_axes[1]),
                names.index(rig.insert_axis))
    if all(a in names for a in ("x", "y", "z")):
        return names.index("x"), names.index("z"), names.index("y")
    if len(names) >= 3:
        return 0, 1, 2
    return None


def _endpoints(ax, P: Sequence[np.ndarray], colour: str, size: float = 6.0) -> None:
    start = np.array([p[0] for p in P]).T  # (dim, k)
    end = np.array([p[-1] for p in P]).T
    ax.plot(*start, marker="o", ms=size, color=colour, mec="black", mew=0.7, ls="none", zorder=5)
    ax.plot(*end, marker="s", ms=size, color=colour, mec="black", mew=0.7, ls="none", zorder=5)


def _panel_title(res: Any, rig: Any) -> str:
    m = res.metrics
    lines = [res.label]
    if "holes_inserted" in m:
        c = m["collisions"]
        lines.append(f"{m['holes_inserted']}/{m['n_holes']} holes, {c} collision{'s' if c != 1 else ''}")
    if "path_error_mean" in m:
        lines.append(f"path error {m['path_error_mean']:.2f}, align. {m['alignment_error_percent']:.2f}%")
    if len(lines) == 1:
        lines.append(f"K = {m['components']}")
    return "\n".join(lines)


def _holes_3d(ax, rig: Any) -> None:
    a = np.linspace(0, TWO_PI, 60)
    for cx, cz in rig.holes:
        ax.plot(cx + rig.hole_radius * np.cos(a), cz + rig.hole_radius * np.sin(a),
                np.full(a.shape, rig.plate_height), color="0.35", lw=1.0)


def _holes_2d(ax, rig: Any) -> None:
    for k, (cx, cz) in enumerate(rig.holes):
        ax.add_patch(Circle((cx, cz), rig.hole_radius, fill=False, ec="0.25", lw=1.2, zorder=1))
        ax.add_patch(Circle((cx, cz), rig.clearance, fill=False, ec="0.55", lw=0.8, ls=":", zorder=1))
        ax.annotate(str(k), (cx, cz), xytext=(rig.hole_radius * 0.8, rig.hole_radius * 0.8),
                    textcoords="offset points", fontsize=8, color="0.25")


# --- the figures -------------------------------------------------------------------------
def reproductions_figure(demos: Sequence[Demo], comparison: Any, rig: Any = None,
                         units: str | None = None) -> Figure:
    """Fig. 4-like panel (see :func:`plot_reproductions`)."""
    demos = list(demos)
    results = list(comparison.results.values())
    if not demos or not results:
        raise TeleprimError("nothing to plot: no demos or no methods")
    names = list(results[0].model.names)
    u = _units(units, results[0].model, rig)
    ax3 = _axes_of(names, rig)
    ncol = 1 + len(results)
    fig = Figure(figsize=(4.2 * ncol, 8.6), layout="constrained")
    top = [fig.add_subplot(2, ncol, i + 1, projection="3d" if ax3 else None) for i in range(ncol)]
    bottom = [fig.add_subplot(2, ncol, ncol + i + 1) for i in range(ncol)]
    allX = np.vstack([d.X for d in demos] + [r.rollout.X for r in results])
    lo, hi = allX.min(axis=0), allX.max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1e-9)
    lo, hi = lo - pad, hi + pad

    def draw_top(ax, X, colour, lw, alpha=1.0, t=None):
        if ax3:
            a, b, v = ax3
            ax.plot(X[:, a], X[:, b], X[:, v], color=colour, lw=lw, alpha=alpha)
        else:
            for d in range(X.shape[1]):
                ax.plot(t, X[:, d], color=colour, lw=lw, alpha=alpha, ls=["-", "--", ":"][d % 3])

    plane = (ax3[0], ax3[1]) if ax3 else ((0, 1) if len(names) >= 2 else None)

    def draw_plane(ax, X, colour, lw, alpha=1.0, t=None, ends=True):
        if plane:
            a, b = plane
            ax.plot(X[:, a], X[:, b], color=colour, lw=lw, alpha=alpha)
            if ends:
                _endpoints(ax, [X[:, [a, b]]], colour)
        else:
            ax.plot(t, X[:, 0], color=colour, lw=lw, alpha=alpha)

    def ends_top(ax, X, colour, t):
        if ax3:
            _endpoints(ax, [X[:, list(ax3)]], colour)
        else:
            for d in range(X.shape[1]):
                _endpoints(ax, [np.array([t, X[:, d]]).T], colour, size=5)

    for col in range(ncol):
        ax_t, ax_b = top[col], bottom[col]
        if col == 0:
            for j, d in enumerate(demos):
                c = DEMO_COLOURS[j % len(DEMO_COLOURS)]
                draw_top(ax_t, d.X, c, 1.0, t=d.t)
                ends_top(ax_t, d.X, c, d.t)
                draw_plane(ax_b, d.X, c, 1.0, t=d.t)
            ax_t.set_title(f"Demonstrations (n = {len(demos)})", fontsize=10)
            if not ax3:
                ax_t.legend(handles=[Line2D([], [], color="0.3", ls=["-", "--", ":"][d % 3], label=n)
                                     for d, n in enumerate(names)], fontsize=7, loc="best")
            ax_b.legend(handles=[Line2D([], [], color=DEMO_COLOURS[j % len(DEMO_COLOURS)], label=_demo_label(d, j))
                                 for j, d in enumerate(demos)], fontsize=7, loc="best", framealpha=0.8)
        else:
            res = results[col - 1]
            c = METHOD_COLOURS.get(res.method, "#0072B2")
            R = res.rollout
            for d in demos:  # the demos as context, faint
                draw_top(ax_t, d.X, CONTEXT_GREY, 0.6, alpha=0.6, t=d.t)
                draw_plane(ax_b, d.X, CONTEXT_GREY, 0.6, alpha=0.6, t=d.t, ends=False)
            draw_top(ax_t, R.X, c, 1.8, t=R.t)
            ends_top(ax_t, R.X, c, R.t)
            draw_plane(ax_b, R.X, c, 1.8, t=R.t)
            ax_t.set_title(_panel_title(res, rig), fontsize=10)
        if ax3:
            a, b, v = ax3
            ax_t = cast("Axes3D", ax_t)  # projection="3d" above
            ax_t.set_xlabel(f"{names[a]} ({u})", fontsize=8, labelpad=-2)
            ax_t.set_ylabel(f"{names[b]} ({u})", fontsize=8, labelpad=-2)
            ax_t.set_zlabel(f"{names[v]} ({u})", fontsize=8, labelpad=-2)
            ax_t.set_xlim(lo[a], hi[a])
            ax_t.set_ylim(lo[b], hi[b])
            ax_t.set_zlim(lo[v], hi[v])
            ax_t.set_box_aspect((hi[a] - lo[a], hi[b] - lo[b], hi[v] - lo[v]), zoom=0.9)
            ax_t.tick_params(labelsize=7, pad=0)
            ax_t.view_init(elev=22, azim=-60)
            if rig is not None:
                _holes_3d(ax_t, rig)
        else:
            ax_t.set_xlabel("t (s)", fontsize=8)
            ax_t.set_ylabel(f"position ({u})", fontsize=8)
        if plane:
            a, b = plane
            if rig is not None:
                _holes_2d(ax_b, rig)
            ax_b.set_xlim(lo[a], hi[a])
            ax_b.set_ylim(lo[b], hi[b])
            ax_b.set_aspect("equal", adjustable="box")
            ax_b.set_xlabel(f"{names[a]} ({u})", fontsize=8)
            ax_b.set_ylabel(f"{names[b]} ({u})", fontsize=8)
            ax_b.set_title(f"plane {names[a]}–{names[b]}" + (" with the holes" if rig is not None else ""),
                           fontsize=9)
        else:
            ax_b.set_xlabel("t (s)", fontsize=8)
            ax_b.set_ylabel(f"{names[0]} ({u})", fontsize=8)
        ax_b.tick_params(labelsize=7)
        ax_b.grid(True, lw=0.3, alpha=0.5)
    markers = [Line2D([], [], marker="o", color="0.5", mec="black", ls="none", label="start"),
               Line2D([], [], marker="s", color="0.5", mec="black", ls="none", label="end")]
    markers += [Line2D([], [], color=METHOD_COLOURS.get(r.method, "#0072B2"), lw=1.8, label=r.label)
                for r in results]
    markers.append(Line2D([], [], color=CONTEXT_GREY, lw=1, label="demonstrations"))
    fig.legend(handles=markers, loc="outside lower center", ncol=len(markers), fontsize=8, frameon=False)
    K = comparison.settings.get("components")
    fig.suptitle(f"Autonomous reproductions, {comparison.settings.get('kind', '')} task, same K = {K} "
                 f"for every method", fontsize=11)
    return fig


def plot_reproductions(demos: Sequence[Demo], comparison: Any, rig: Any = None, *, path: PathLike,
                       units: str | None = None) -> Path:
    """Fig. 4-like panel: the demos and each method's autonomous reproduction.

    Top row: 3-D (the rig's plane axes horizontal, its insertion axis vertical; without a
    rig x, z, y or the first three DOFs); bottom row: the rig's plane (e.g. x–z) with the
    holes as circles (solid: hole radius; dotted: clearance for the peg's axis). Starts are
    circles, ends squares; titles give each method's holes and collisions.

    Parameters
    ----------
    demos : sequence of Demo
    comparison : Comparison
    rig : Rig, optional
    path : path-like
        PNG to write (keyword).
    units : str, optional
        Axis units; default the model's, else the rig's, else "mm".

    Returns
    -------
    Path
    """
    return _write_png(reproductions_figure(demos, comparison, rig, units), path)


def _progress_to_phase(u: ArrayLike) -> np.ndarray:
    return TWO_PI * np.asarray(u)


def _phase_to_progress(s: ArrayLike) -> np.ndarray:
    return np.asarray(s) / TWO_PI


def phases_figure(demos: Sequence[Demo], model: Primitive) -> Figure:
    """Estimated progress of each demo against its own time (see :func:`plot_phases`)."""
    from teleprim.learning.phases import demo_progress

    demos = list(demos)
    tr = model.training
    n = len(tr.progress or [])
    if n != len(demos):
        raise TeleprimError(f"the model was trained on {n} demos, {len(demos)} were given")
    ref = int(tr.recorded("reference"))
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for j, d in enumerate(demos):
        u = demo_progress(model, j, d.t)
        if j == ref:
            ax.plot(d.t, u, color="black", lw=2.6, label=f"{_demo_label(d, j)} (reference)", zorder=4)
        else:
            ax.plot(d.t, u, color=DEMO_COLOURS[j % len(DEMO_COLOURS)], lw=1.4, label=_demo_label(d, j))
    rhythmic = model.phase.circular
    ax.set_xlabel("time of each demo (s)")
    ax.set_ylabel("estimated progress on the reference clock\n(fraction of a " +
                  ("cycle)" if rhythmic else "movement)"))
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, lw=0.3, alpha=0.5)
    if rhythmic:
        sec = ax.secondary_yaxis("right", functions=(_progress_to_phase, _phase_to_progress))
        sec.set_ylabel("phase s (rad)")
        sec.set_yticks(np.pi * np.array([0, 0.5, 1, 1.5, 2]), ["0", "π/2", "π", "3π/2", "2π"])
    from teleprim.evaluation.compare import LABELS

    ax.set_title(f"Estimated phases — {LABELS.get(model.method, model.method)}, "
                 f"aligned by {model.method if tr.aligned_on is None else tr.aligned_on}", fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    return fig


def plot_phases(demos: Sequence[Demo], model: Primitive, path: PathLike) -> Path:
    """Estimated phase of every training demo against its own time; the reference in black.

    The left axis is progress on the reference's clock in [0, 1]; a rhythmic model also
    shows the phase in radians on the right. A flat stretch is where the demo is estimated
    to stand still relative to the reference (e.g. a hesitation).
    """
    return _write_png(phases_figure(demos, model), path)


def log_likelihood_figure(model: Primitive | Sequence[Primitive]) -> Figure:
    """EM objective per iteration, one panel per model (see :func:`plot_log_likelihood`)."""
    from teleprim.evaluation.compare import LABELS

    models = cast("list[Primitive]", [model] if hasattr(model, "training") else list(model))
    if not models:
        raise TeleprimError("nothing to plot: no models")
    fig = Figure(figsize=(4.4 * len(models), 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    for i, m in enumerate(models):
        ax = fig.add_subplot(1, len(models), i + 1)
        h = np.asarray(m.training.log_likelihood or [], dtype=float)
        if h.size == 0:
            ax.text(0.5, 0.5, "no objective recorded", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.plot(np.arange(h.size), h, color=METHOD_COLOURS.get(m.method, "#0072B2"), marker="o",
                    ms=3, lw=1.4)
            finite = h[np.isfinite(h)]
            rest = h[1:][np.isfinite(h[1:])]
            if rest.size >= 2 and np.isfinite(h[0]) and (rest.min() - h[0]) > 5 * max(np.ptp(rest), 1e-12):
                # The initial guess is far below the rest: keep the rest readable.
                pad = 0.08 * max(np.ptp(rest), 1e-9 * max(abs(rest.max()), 1.0))
                ax.set_ylim(rest.min() - pad, rest.max() + pad)
                ax.annotate(f"iteration 0: {h[0]:.6g}\n(below the axis)", xy=(0, rest.min() - pad),
                            xytext=(0.2, 0.25), textcoords="axes fraction", fontsize=7,
                            arrowprops={"arrowstyle": "->", "color": "0.4"})
            elif finite.size == 0:
                ax.text(0.5, 0.5, "objective not finite", ha="center", va="center", transform=ax.transAxes)
        r = np.asarray(m.training.retimed_log_likelihood or [], dtype=float)
        if r.size and np.isfinite(r).all():
            # The refit's objective is over other data (the re-timed demos): its own axis,
            # its iterations after the EM's.
            twin = ax.twinx()
            twin.plot(h.size + np.arange(r.size), r, color="0.35", ls="--", lw=1.2,
                      label="refit on re-timed demos")
            twin.set_ylabel("refit log-likelihood (re-timed demos)", fontsize=8, color="0.35")
            twin.tick_params(labelsize=7, colors="0.35")
            twin.legend(loc="lower right", fontsize=7)
        tr = m.training
        conv = "converged" if tr.converged else "stopped at max_iter"
        ax.set_title(f"{LABELS.get(m.method, m.method)}\nK = {tr.components}, "
                     f"{tr.iterations} iterations, {conv}", fontsize=9)
        ax.set_xlabel("EM iteration" + (", then refit iteration" if r.size else ""))
        ax.set_ylabel("log-likelihood (objective)")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=8)
    return fig


def plot_log_likelihood(model: Primitive | Sequence[Primitive], path: PathLike) -> Path:
    """The EM objective per iteration.

    ``model`` is a Primitive, or a sequence of them (one panel each: the baselines' objective
    is a plain GMM log-likelihood over other variables, so the panels do not share an axis).
    """
    return _write_png(log_likelihood_figure(model), path)


# --- the compare output ------------------------------------------------------------------
def comparison_files(demos: Sequence[Demo], comparison: Any, outdir: PathLike, rig: Any = None,
                     units: str | None = None) -> list[tuple[Path, bytes | str]]:
    """Everything ``teleprim compare`` writes, rendered in memory.

    ``metrics.json``, ``metrics.md``, ``reproductions.png``, ``phases_<method>.png`` per
    method and ``log_likelihood.png`` (every method's objective, the EM first).
    """
    from teleprim.evaluation.compare import metrics_table, to_json_dict

    out = Path(outdir)
    files: list[tuple[Path, bytes | str]] = [
        (out / "metrics.json", json.dumps(to_json_dict(comparison), indent=2, allow_nan=False) + "\n"),
        (out / "metrics.md", metrics_table(comparison)),
        (out / "reproductions.png", render_png(reproductions_figure(demos, comparison, rig, units))),
    ]
    for method, res in comparison.results.items():
        files.append((out / f"phases_{method}.png", render_png(phases_figure(demos, res.model))))
    models = [r.model for r in comparison.results.values()]
    files.append((out / "log_likelihood.png", render_png(log_likelihood_figure(models))))
    return files


__all__ = [
    "DEMO_COLOURS",
    "METHOD_COLOURS",
    "comparison_files",
    "log_likelihood_figure",
    "phases_figure",
    "plot_log_likelihood",
    "plot_phases",
    "plot_reproductions",
    "real_motion_figure",
    "render_png",
    "reproductions_figure",
]


def real_motion_figure(results: Sequence[Any]) -> bytes:
    """LASA shapes (:class:`teleprim.evaluation.lasa.ShapeResult`): one panel per shape, the
    demos grey, the demos' mean shape dashed, each method's reproduction (start and goal
    given) in its colour; PNG bytes."""
    n = max(len(results), 1)
    fig = Figure(figsize=(3.6 * n, 3.6))
    FigureCanvasAgg(fig)
    for i, res in enumerate(results):
        ax = fig.add_subplot(1, n, i + 1)
        for d in res.dataset.demos:
            ax.plot(d.X[:, 0], d.X[:, 1], color=CONTEXT_GREY, lw=0.8)
        ax.plot(res.mean[:, 0], res.mean[:, 1], "k--", lw=1.3, label="demos' mean")
        for m, colour in METHOD_COLOURS.items():
            if m in res.paths:
                P = res.paths[m]
                ax.plot(P[:, 0], P[:, 1], color=colour, lw=1.1, label=m)
        ax.plot(*res.goal, "ks", ms=4)
        ax.set_title(f"{res.shape} (seed {res.seed})", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return render_png(fig)

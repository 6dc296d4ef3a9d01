"""Figures of shared-teleoperation runs and of the simulated user study (Figs. 9-13).

Built like :mod:`teleprim.report.plots`: :class:`matplotlib.figure.Figure` on the Agg
canvas, never ``pyplot``, Okabe–Ito colours, PNG bytes from
:func:`~teleprim.report.plots.render_png`.

- :func:`study_figures`: ``study_time.png`` (Fig. 10-like) and ``study_errors.png``
  (Fig. 11-like): per unit (subject or data set) the mean with min/max whiskers over its
  trials, and over all units the mean with its 95 % confidence interval (t, over the units)
  and each unit's mean as a dot;
- :func:`clock_figure`: the agent's clock against time (Figs. 9c/d/g/h, 13b);
- :func:`session_figure`: one run's path over the rig and its axes against time
  (Figs. 9a/b/e/f, 13a).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from teleprim.errors import TeleprimError
from teleprim.report.plots import OKABE_ITO, _holes_2d, _units, render_png
from teleprim.report.study_text import unit_label

MODE_COLOURS = {
    "human-only": OKABE_ITO["vermillion"], "human-sync": OKABE_ITO["orange"],
    "agent-sync": OKABE_ITO["blue"], "autonomous": OKABE_ITO["bluish green"],
}
RUN_COLOURS = (OKABE_ITO["blue"], OKABE_ITO["vermillion"], OKABE_ITO["bluish green"], OKABE_ITO["orange"],
               OKABE_ITO["reddish purple"], OKABE_ITO["sky blue"], OKABE_ITO["black"])
MEASURE_LABELS = {"execution_time": "execution time (s)", "collisions": "collisions (count)",
                  "missed_holes": "missed holes (count)"}


def _colour(mode: str, j: int = 0) -> str:
    return MODE_COLOURS.get(mode, RUN_COLOURS[j % len(RUN_COLOURS)])


def _bars(ax, x: np.ndarray, stats: Sequence[dict[str, float]], colour: str, width: float, label: str | None) -> None:
    mean = np.array([s["mean"] for s in stats])
    lo = mean - np.array([s["min"] for s in stats])
    hi = np.array([s["max"] for s in stats]) - mean
    ax.bar(x, mean, width, color=colour, edgecolor="black", linewidth=0.6, label=label)
    ax.errorbar(x, mean, yerr=[lo, hi], fmt="none", ecolor="black", elinewidth=1.0, capsize=3)


# --- the study ---------------------------------------------------------------------------
def _ci_bars(ax, x: float, d: dict[str, Any], unit_values: Sequence[float], colour: str, width: float) -> None:
    """A bar at the mean over units, whiskers at its confidence interval (none if n < 2),
    and the units' own means as dots."""
    ax.bar([x], [d["mean"]], width, color=colour, edgecolor="black", linewidth=0.6)
    if d["ci_low"] is not None:
        ax.errorbar([x], [d["mean"]], yerr=[[d["mean"] - d["ci_low"]], [d["ci_high"] - d["mean"]]], fmt="none",
                    ecolor="black", elinewidth=1.2, capsize=5)
    v = np.asarray(unit_values, float)
    jitter = np.linspace(-0.25, 0.25, v.size) * width if v.size > 1 else np.zeros(1)
    ax.plot(x + jitter, v, ls="none", marker="o", ms=3.5, mfc="white", mec="black", mew=0.7, zorder=4)


def _units_of(result: Any, modes: Sequence[str]) -> tuple[str, list[Any], dict[str, dict[Any, dict]]]:
    """The figure's per-unit groups: data sets (their trials' min/max) or subjects."""
    st = result.statistics
    if st and st.get("unit") == "dataset":
        groups: dict[str, dict[Any, dict]] = {}
        for mode in modes:
            groups[mode] = {}
            for d in st["units"]:
                v = [r["execution_time"] for r in result.rows if r["mode"] == mode and r["dataset"] == d]
                groups[mode][d] = {"execution_time": {"mean": float(np.mean(v)), "min": float(np.min(v)),
                                                      "max": float(np.max(v))}}
        return "data set", list(st["units"]), groups
    subjects = sorted({k for m in modes for k in result.per_subject[m]}, key=lambda k: (str(type(k)), k))
    return "subject", subjects, {m: result.per_subject[m] for m in modes}


def _tick(result: Any, kind: str, k: Any) -> str:
    if kind == "data set":
        return f"D{unit_label(result, k)}"
    return f"S{k + 1}" if isinstance(k, int) else str(k)


def _ci_note(result: Any) -> str:
    st = result.statistics
    if not st:
        return "bars: mean, whiskers: min-max"
    unit = "data set" if st["unit"] == "dataset" else st["unit"]
    return (f"right: mean over {st['n_units']} {unit}s, whiskers: {round(100 * st['level'])} % CI, "
            f"dots: each {unit}")


def study_time_figure(result: Any) -> Figure:
    """Execution time per mode: per unit (min/max over its trials) and over all units
    (mean, 95 % confidence interval over the units, each unit's mean as a dot)."""
    modes = [m for m in result.modes if m in result.summary]
    if not modes:
        raise TeleprimError("nothing to plot: the study has no modes")
    kind, units, groups = _units_of(result, modes)
    fig = Figure(figsize=(4.0 + 0.9 * min(len(units), 12) + 2.5, 4.2), layout="constrained")
    gs = fig.add_gridspec(1, 2, width_ratios=[max(min(len(units), 12), 1), 1.6])
    ax = fig.add_subplot(gs[0, 0])
    w = 0.8 / len(modes)
    x = np.arange(len(units), dtype=float)
    for j, mode in enumerate(modes):
        stats = [groups[mode][k]["execution_time"] for k in units]
        _bars(ax, x + (j - (len(modes) - 1) / 2) * w, stats, _colour(mode, j), w, mode)
    ax.set_xticks(x, [_tick(result, kind, k) for k in units], rotation=90 if len(units) > 16 else 0,
                  fontsize=8 if len(units) > 16 else None)
    ax.set_xlabel(kind)
    ax.set_ylabel(MEASURE_LABELS["execution_time"])
    ax.set_title(f"per {kind} (whiskers: min-max over trials)", fontsize=9)
    top = max(groups[m][k]["execution_time"]["max"] for m in modes for k in units)
    ax.set_ylim(0, 1.2 * top if top > 0 else 1.0)  # headroom for the legend
    ax.legend(fontsize=8, loc="upper left", ncols=len(modes))
    ax.grid(axis="y", alpha=0.3)
    ax2 = fig.add_subplot(gs[0, 1], sharey=ax)
    st = result.statistics
    for j, mode in enumerate(modes):
        if st:
            _ci_bars(ax2, float(j), st["modes"][mode]["execution_time"], st["per_unit"][mode]["execution_time"],
                     _colour(mode, j), 0.7)
        else:
            _bars(ax2, np.array([j], float), [result.summary[mode]["execution_time"]], _colour(mode, j), 0.7, None)
    ax2.set_xticks(np.arange(len(modes)), modes, rotation=20)
    ax2.set_title(f"all {kind}s", fontsize=9)
    ax2.grid(axis="y", alpha=0.3)
    n = result.settings
    size = f"{n['datasets']} data sets x " if "datasets" in n else ""
    fig.suptitle(f"Execution time ({size}{n.get('subjects')} subjects x {n.get('trials')} trials; "
                 f"{_ci_note(result)})", fontsize=9)
    return fig


def study_errors_figure(result: Any) -> Figure:
    """Collisions and missed holes per mode: mean over units with its 95 % confidence
    interval and each unit's mean (without statistics: mean over trials, min/max)."""
    modes = [m for m in result.modes if m in result.summary]
    if not modes:
        raise TeleprimError("nothing to plot: the study has no modes")
    st = result.statistics
    fig = Figure(figsize=(8.0, 4.0), layout="constrained")
    for i, measure in enumerate(("collisions", "missed_holes")):
        ax = fig.add_subplot(1, 2, i + 1)
        for j, mode in enumerate(modes):
            if st:
                _ci_bars(ax, float(j), st["modes"][mode][measure], st["per_unit"][mode][measure], _colour(mode, j), 0.7)
            else:
                _bars(ax, np.array([j], float), [result.summary[mode][measure]], _colour(mode, j), 0.7, None)
        ax.set_xticks(np.arange(len(modes)), modes, rotation=20)
        unit = "data set" if st and st["unit"] == "dataset" else "subject"
        ax.set_ylabel(MEASURE_LABELS[measure] + (f" per trial, mean per {unit}" if st else ""))
        ax.set_ylim(bottom=min(0.0, *(st["modes"][m][measure]["ci_low"] or 0.0 for m in modes)) if st else 0)
        ax.grid(axis="y", alpha=0.3)
        ax.set_title(measure.replace("_", " ") + " per trial")
    fig.suptitle(f"Collisions and missed holes ({_ci_note(result).replace('right: ', 'bars: ')})", fontsize=9)
    return fig


def study_figures(result: Any) -> dict[str, bytes]:
    """``{"study_time.png": ..., "study_errors.png": ...}`` as PNG bytes."""
    return {"study_time.png": render_png(study_time_figure(result)),
            "study_errors.png": render_png(study_errors_figure(result))}


# --- runs --------------------------------------------------------------------------------
def _autonomy_start(res: Any) -> float | None:
    au = np.asarray(res.autonomous, bool)
    return float(res.t[np.argmax(au)]) if au.any() else None


def clock_figure_obj(results: Sequence[Any], labels: Sequence[str] | None = None) -> Figure:
    """The clock of each run against time, one panel per run (see :func:`clock_figure`)."""
    results = list(results)
    if not results:
        raise TeleprimError("nothing to plot: no runs")
    labels = list(labels) if labels is not None else [r.mode for r in results]
    if len(labels) != len(results):
        raise TeleprimError(f"{len(labels)} labels for {len(results)} runs")
    fig = Figure(figsize=(7.0, 1.2 + 2.1 * len(results)), layout="constrained")
    axes = fig.subplots(len(results), 1, sharex=True, squeeze=False)[:, 0]
    for j, (res, label, ax) in enumerate(zip(results, labels, axes, strict=True)):
        colour = _colour(res.mode, j)
        s = np.asarray(res.s, float)
        if not np.isfinite(s).any():
            ax.text(0.5, 0.5, "no agent: no clock", transform=ax.transAxes, ha="center", va="center",
                    color="0.4")
        else:
            ax.plot(res.t, s, color=colour, lw=1.4, label=f"{label}: clock")
            s0 = s[np.isfinite(s)][0]
            ax.plot(res.t, s0 + res.learned_rate * (res.t - res.t[0]), color="black", ls="--", lw=0.9,
                    label="autonomous pace")
            ta = _autonomy_start(res)
            if ta is not None:
                ax.axvline(ta, color=OKABE_ITO["bluish green"], ls=":", lw=1.3)
                ax.plot([ta], [np.interp(ta, res.t, s)], marker="v", color=OKABE_ITO["bluish green"],
                        ms=7, ls="none", label="autonomy starts")
            ax.legend(fontsize=7, loc="upper left")
        m = res.metrics()
        ax.set_title(f"{label}: {m['n_inserted']} holes, {m['collisions']} collisions, "
                     f"{res.execution_time:.1f} s", fontsize=9)
        ax.set_ylabel("clock s (rad)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    return fig


def clock_figure(results: Sequence[Any], labels: Sequence[str] | None = None) -> bytes:
    """Figs. 9c/d/g/h, 13b-like: the agent's clock against time for each run, the
    autonomous pace dashed, the start of full autonomy marked; PNG bytes."""
    return render_png(clock_figure_obj(results, labels))


def session_figure_obj(result: Any, rig: Any, units: str | None = None) -> Figure:
    """One run over the rig (see :func:`session_figure`)."""
    names = list(result.names)
    try:
        ia, ib = names.index(rig.plane_axes[0]), names.index(rig.plane_axes[1])
        iy = names.index(rig.insert_axis)
    except ValueError:
        raise TeleprimError(f"the run's DOFs {names} lack the rig's axes") from None
    u = _units(units, None, rig)
    op_axes = set(result.settings.get("operator_axes", names if result.operator_only else []))

    def who(name: str) -> str:
        return "operator" if name in op_axes else "agent"

    X, t = np.asarray(result.X), np.asarray(result.t)
    colour = _colour(result.mode)
    fig = Figure(figsize=(11.0, 4.6), layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.3])
    ax = fig.add_subplot(gs[:, 0])
    _holes_2d(ax, rig)
    ax.plot(X[:, ia], X[:, ib], color=colour, lw=1.2)
    ax.plot(X[0, ia], X[0, ib], marker="o", ms=8, color=colour, mec="black", mew=0.7, ls="none",
            label="start", zorder=5)
    ax.plot(X[-1, ia], X[-1, ib], marker="s", ms=8, color=colour, mec="black", mew=0.7, ls="none",
            label="end", zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{names[ia]} ({u}) [{who(names[ia])}]")
    ax.set_ylabel(f"{names[ib]} ({u}) [{who(names[ib])}]")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    m = result.metrics()
    ax.set_title(f"{result.mode}: {m['n_inserted']}/{rig.n_holes} holes, {m['collisions']} collisions",
                 fontsize=9)
    ay = fig.add_subplot(gs[0, 1])
    ay.plot(t, X[:, iy], color=colour, lw=1.2, label=f"{names[iy]} [{who(names[iy])}]")
    ay.axhline(rig.plate_height, color="0.35", lw=0.9, label="plate surface")
    ay.axhline(rig.plate_height - rig.hole_depth, color="0.6", lw=0.9, ls=":", label="hole bottom")
    ta = _autonomy_start(result)
    ap = fig.add_subplot(gs[1, 1], sharex=ay)
    for k, (i, c) in enumerate(((ia, OKABE_ITO["bluish green"]), (ib, OKABE_ITO["reddish purple"]))):
        ap.plot(t, X[:, i], color=c, lw=1.2, ls="-" if k == 0 else "--", label=f"{names[i]} [{who(names[i])}]")
    for a in (ay, ap):
        if ta is not None:
            a.axvline(ta, color=OKABE_ITO["bluish green"], ls=":", lw=1.3, label="autonomy starts" if a is ay else None)
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    ay.set_ylabel(f"{names[iy]} ({u})")
    ay.set_title(f"insert axis {names[iy]} and plane axes against time ({result.execution_time:.1f} s)", fontsize=9)
    ap.set_ylabel(f"{names[ia]}, {names[ib]} ({u})")
    ap.set_xlabel("time (s)")
    return fig


def session_figure(result: Any, rig: Any, units: str | None = None) -> bytes:
    """Figs. 9a/b/e/f, 13a-like: the run's path in the rig's plane with the holes (start
    circle, end square), and its insert-axis and plane coordinates against time, each axis
    labelled operator- or agent-driven; PNG bytes."""
    return render_png(session_figure_obj(result, rig, units))


__all__ = ["MODE_COLOURS", "clock_figure", "session_figure", "study_figures"]

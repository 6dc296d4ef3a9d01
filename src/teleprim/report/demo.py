"""The files of the main job (``teleprim demo``), rendered in memory from its results.

:func:`teleprim.evaluation.demo.run_demo` computes; this module turns its
:class:`~teleprim.evaluation.demo.DemoResult` into the data, model, comparison, figures,
``metrics.json`` and ``report.html`` that the CLI writes in one go.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from teleprim import io as tio
from teleprim.evaluation.demo import FIG9_CASES, HUMAN_SYNC_FAST, DemoResult
from teleprim.report import html
from teleprim.report.plots import comparison_files, real_motion_figure
from teleprim.report.sharing_plots import clock_figure, session_figure, study_figures


def demo_files(result: DemoResult, outdir: str | os.PathLike[str]) -> list[tuple[Path, bytes | str]]:
    """Every file of the main job, rendered in memory.

    Parameters
    ----------
    result : DemoResult
        What :func:`teleprim.evaluation.demo.run_demo` computed.
    outdir : path-like
        The folder the files are meant for (nothing is written here).

    Returns
    -------
    list of (Path, bytes or str)
        Data (``data/demo_NN.csv``, ``data/operator.csv``, ``data/rig.json``), ``model.json``,
        the comparison's files, the figures, ``metrics.json`` and ``report.html``.
    """
    out = Path(outdir)
    files: list[tuple[Path, bytes | str]] = []
    for i, demo in enumerate(result.data.demos):
        name = f"demo_{i:02d}.csv" if i < 4 else "operator.csv"
        files.append((out / "data" / name, tio.csv_text(("t", *demo.names), [demo.t, *demo.X.T])))
    files.append((out / "data" / "rig.json", json.dumps(result.data.rig.to_dict(), indent=2) + "\n"))
    files.append((out / "model.json", result.model.to_json()))
    files += comparison_files(result.data.demos[:4], result.comparison, out / "comparison", result.data.rig)
    labels = [c.label for c in (*FIG9_CASES, HUMAN_SYNC_FAST)]
    runs = [result.sessions[k] for k in labels]
    files.append((out / "clock.png", clock_figure(runs, labels)))
    for k in labels:
        files.append((out / f"run_{k}.png", session_figure(result.sessions[k], result.data.rig)))
    files += [(out / name, png) for name, png in study_figures(result.study).items()]
    if result.real_motion:
        files.append((out / "real_motion.png", real_motion_figure(result.real_motion)))
    metrics = result.metrics()
    files.append((out / "metrics.json", json.dumps(metrics, indent=2, allow_nan=False) + "\n"))
    files.append((out / "report.html", html.render(metrics)))
    return files


__all__ = ["demo_files"]

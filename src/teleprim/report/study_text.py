"""The simulated study as Markdown (``study.md``): trials, units, confidence intervals, tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

_UNIT = {"dataset": "data set", "subject": "subject"}
MEASURE_NAMES = {"execution_time": "execution time (s)", "collisions": "collisions", "missed_holes": "missed holes"}


def _num(v: float | None, fmt: str = ".2f") -> str:
    return "—" if v is None else f"{v:{fmt}}"


def _p(v: float | None) -> str:
    if v is None:
        return "—"
    return f"{v:.2g}" if v < 0.001 else f"{v:.3f}"


def _described(d: dict[str, Any]) -> str:
    """``mean ± sd [ci_low, ci_high]``, or the reason when n is too small."""
    if d["sd"] is None:
        return f"{d['mean']:.2f} (n = {d['n']}: {d['status']})"
    return f"{d['mean']:.2f} ± {d['sd']:.2f} [{d['ci_low']:.2f}, {d['ci_high']:.2f}]"


def _test(t: dict[str, Any], name: str, key: str) -> str:
    if t["p"] is None:
        return f"— ({t['status']})"
    return f"{name} = {t['statistic']:.2f}{key}, p = {_p(t['p'])}"


def unit_label(result: Any, u: Any) -> str:
    """A unit as a reader finds it again: a data set by its generator seed (``--data-seed``
    plus its index, so ``--data-seed 10``'s first is 10, not 0), a subject as it is."""
    if result.statistics and result.statistics.get("unit") == "dataset":
        return str(int(result.settings.get("data_seed", 0)) + int(u))
    return str(u)


def study_markdown(result: Any) -> str:
    """``study.md``: the per-trial table, then per mode mean ± sd [95 % CI] over the
    independent units, the paired tests between modes, the ordering, and every unit's means.

    Parameters
    ----------
    result : StudyResult

    Returns
    -------
    str
    """
    st = result.statistics
    modes = [m for m in result.modes if m in result.summary]
    lines = [("| mode | execution time (s) mean [min, max] | collisions mean [min, max] | "
              "missed holes mean [min, max] | success |"), "|---|---|---|---|---|"]
    for mode in modes:
        sm = result.summary[mode]
        cells = [f"{sm[k]['mean']:.2f} [{sm[k]['min']:.2f}, {sm[k]['max']:.2f}]"
                 for k in ("execution_time", "collisions", "missed_holes")]
        lines.append(f"| {mode} | {' | '.join(cells)} | {sm['success_rate']:.2f} |")
    if not st:
        return "\n".join(lines) + "\n"
    unit, n = st["unit"], st["n_units"]
    level = round(100 * st["level"])
    across = (f"{n} data sets ({result.settings.get('subjects')} subjects x {result.settings.get('trials')} trials "
              "each, averaged per data set)" if unit == "dataset"
              else f"{n} subjects ({result.settings.get('trials')} trials each, averaged per subject)")
    lines += ["", (f"Over trials above; below over the independent units: {across}. "
                   f"Mean ± sd [{level} % t interval] of the unit means; paired tests on the unit means "
                   "(the paired t-test is the one reported; Wilcoxon signed-rank beside it)."), "",
              "| mode | n | " + " | ".join(MEASURE_NAMES[m] for m in MEASURE_NAMES) + " |",
              "|---|---|---|---|---|"]
    for mode in modes:
        d = st["modes"][mode]
        lines.append(f"| {mode} | {n} | " + " | ".join(_described(d[m]) for m in MEASURE_NAMES) + " |")
    lines += ["", f"| pair (A − B) | measure | mean difference [{level} % CI] | paired t | Wilcoxon |",
              "|---|---|---|---|---|"]
    for pair, res in st["pairs"].items():
        for m, name in MEASURE_NAMES.items():
            r = res[m]
            df = f" (df {r['t']['df']})"
            lines.append(f"| {pair} | {name} | {_described(r['difference'])} | "
                         f"{_test(r['t'], 't', df)} | {_test(r['wilcoxon'], 'W', '')} |")
    lines += [""]
    for m, name in MEASURE_NAMES.items():
        o = st["ordering"][m]
        lowest = ", ".join(f"{mo} {k}" for mo, k in o["lowest_in_units"].items())
        order = o["by_mean"][0]
        for a, b in zip(o["by_mean"], o["by_mean"][1:], strict=False):
            order += (" = " if abs(o["means"][a] - o["means"][b]) <= 1e-12 else " < ") + b
        lines.append(f"- {name}: by mean {order}; lowest (or tied) in {lowest} of {n} {_UNIT[unit]}s.")
    lines += ["", f"| {_UNIT[unit]} | " + " | ".join(f"{mo}: time, collisions, missed" for mo in modes) + " |",
              "|---|" + "---|" * len(modes)]
    for i, u in enumerate(st["units"]):
        cells = [", ".join(f"{st['per_unit'][mo][m][i]:.2f}" for m in MEASURE_NAMES) for mo in modes]
        lines.append(f"| {unit_label(result, u)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


__all__ = ["study_markdown", "unit_label"]


def study_files(result: Any, outdir: Path) -> list[tuple[Path, str | bytes]]:
    """``teleprim study``'s files of ``result`` under ``outdir``: study.json, study.md, the
    Figs. 10-11 figures and, when a shared mode ran, the clock figure (for ``teleprim.io``'s
    ``write_folder``)."""
    import json

    from teleprim.io import json_ready
    from teleprim.report.sharing_plots import clock_figure, study_figures

    files: list[tuple[Path, str | bytes]] = [
        (outdir / "study.json", json.dumps(json_ready(result.to_json_dict()), indent=2) + "\n"),
        (outdir / "study.md", study_markdown(result))]
    files += [(outdir / name, png) for name, png in study_figures(result).items()]
    sessions = [result.sessions[m] for m in result.modes if m in result.sessions and m != "human-only"]
    if sessions:
        files.append((outdir / "study_clock.png", clock_figure(sessions, [r.mode for r in sessions])))
    return files

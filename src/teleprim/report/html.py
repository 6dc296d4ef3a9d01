"""``report.html`` of the main job: one self-contained page (figures beside it as PNG).

Every number on the page is rendered from :meth:`DemoResult.metrics` through :func:`num`
inside a ``<span data-key="...">``, so a test can read the page back and check each one
against ``metrics.json``. The conclusions are computed from the numbers, never written in
advance: if a baseline does as well as the EM, the page says so.
"""

from __future__ import annotations

import html
from typing import Any

MODE_LABELS = {"human-only": "human-only", "human-sync": "human-synchronized", "agent-sync": "agent-synchronized"}


def num(value: Any, fmt: str = ".2f") -> str:
    """How a number is printed on the page (and compared with metrics.json by the tests)."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return " ".join(str(int(v)) for v in value) if value else "none"
    return format(float(value), fmt)


def lookup(metrics: dict[str, Any], key: str) -> Any:
    """The value at a dotted ``key`` (``a.b.c``) of the metrics."""
    node: Any = metrics
    for part in key.split("."):
        node = node[part]
    return node


class _Page:
    def __init__(self, metrics: dict[str, Any]) -> None:
        self.m = metrics
        self.parts: list[str] = []

    def v(self, key: str, fmt: str = ".2f") -> str:
        """A number from the metrics, tagged with its key."""
        text = html.escape(num(lookup(self.m, key), fmt))
        return f'<span data-key="{html.escape(key)}" data-fmt="{fmt}">{text}</span>'

    def add(self, text: str) -> None:
        self.parts.append(text)


def _comparison(p: _Page) -> None:
    res = p.m["comparison"]["methods"]
    methods = list(res)
    p.add("<h2>1. Learning from asynchronous demonstrations (Fig. 4)</h2>")
    p.add("<p>Four synthetic teleoperated demonstrations of the peg-in-hole cycle, each with its own "
          "pace, pauses and hesitations, were encoded three ways: by the paper's EM, which treats every "
          "sample's phase as missing and so aligns and encodes at once (<b>em</b>); by DTW alignment to "
          "the reference demonstration followed by GMM/GMR on positions (<b>dtw-gmr</b>); and by DTW on "
          "forcing terms followed by a GMM and a DMP (<b>dtw-dmp</b>). Each learned model then reproduced "
          "one autonomous cycle, scored against the rig (holes inserted, collisions), against the "
          "generator's nominal path (mean distance, mm), against the demonstrations' own mean path "
          "(every demonstration sampled at equal true progress, then averaged: what a learner could at "
          "best reproduce, since the demonstrations themselves stray from the nominal path) and against "
          "the true timing (alignment error, % of a cycle). The EM re-times every demonstration onto the "
          "reference's clock by its estimated phases before its final encoding, so that its forcing terms "
          "carry shapes rather than local speeds.</p>")
    cols = [("fit time (s)", "fit_seconds", ".2f"), ("K", "components", "d"), ("holes", "holes_inserted", "d"),
            ("collisions", "collisions", "d"), ("missed holes", "missed_holes", "d"),
            ("path error mean (mm)", "path_error_mean", ".2f"), ("path error max (mm)", "path_error_max", ".2f"),
            ("distance to the demos' mean (mm)", "demo_mean_error", ".2f"),
            ("alignment error (%)", "alignment_error_percent", ".2f")]
    p.add("<table><tr><th>method</th>" + "".join(f"<th>{h}</th>" for h, _, _ in cols) + "</tr>")
    for m in methods:
        cells = []
        for _, k, f in cols:
            if k in res[m]:
                fmt = f if f != "d" else ".0f"
                value = res[m][k]
                shown = fmt if not isinstance(value, (int, list)) else ""
                cells.append(f"<td>{p.v(f'comparison.methods.{m}.{k}', shown)}</td>")
            else:
                cells.append("<td>n/a</td>")
        p.add(f"<tr><td>{m}</td>{''.join(cells)}</tr>")
    p.add("</table>")
    p.add('<p><img src="comparison/reproductions.png" alt="demonstrations and reproductions"></p>')
    p.add('<p><img src="comparison/phases_em.png" alt="estimated phases"> '
          '<img src="comparison/log_likelihood.png" alt="EM log-likelihood"></p>')
    # Conclusion, from the numbers.
    em = res["em"]["path_error_mean"]
    others = {m: res[m]["path_error_mean"] for m in methods if m != "em"}
    best_other = min(others, key=others.__getitem__)
    holes = {m: res[m].get("holes_inserted") for m in methods}
    if em < others[best_other]:
        verdict = (f"On this seed the EM's reproduction is the closest to the nominal path "
                   f"({num(em)} mm against {num(others[best_other])} mm for {best_other}, the better baseline).")
    else:
        verdict = (f"On this seed the EM is <b>not</b> better than {best_other} on path error "
                   f"({num(em)} mm against {num(others[best_other])} mm): the baseline does as well here.")
    floor = p.m["comparison"]["settings"].get("demo_mean_path_error")
    if floor is not None:
        verdict += (f" The demonstrations' own mean path is "
                    f"{p.v('comparison.settings.demo_mean_path_error', '.2f')} mm "
                    f"from the nominal path, so no reproduction of these demonstrations can be expected "
                    f"to come much closer.")
    if all("demo_mean_error" in res[m] for m in methods):
        dm = {m: res[m]["demo_mean_error"] for m in methods if m != "em"}
        best_dm = min(dm, key=dm.__getitem__)
        closest = "the closest" if res["em"]["demo_mean_error"] <= dm[best_dm] else "<b>not</b> the closest"
        verdict += (f" Against the demonstrations' mean path the EM is {closest} "
                    f"({p.v('comparison.methods.em.demo_mean_error')} mm against "
                    f"{p.v(f'comparison.methods.{best_dm}.demo_mean_error')} mm for {best_dm}).")
    hole_text = ", ".join(f"{m} {num(h)}" for m, h in holes.items())
    p.add(f"<p class='conclusion'>{verdict} Holes inserted by one autonomous cycle: {hole_text} "
          f"of {num(res['em'].get('n_holes'))}.</p>")


def _sharing(p: _Page) -> None:
    s = p.m["shared_teleoperation"]
    cases = p.m["settings"]["fig9_cases"]
    p.add("<h2>2. Agent-synchronized shared teleoperation (Fig. 9)</h2>")
    p.add("<p>The learned EM model drove the axes the operator did not, in a MuJoCo simulation of the "
          "slave and the plate at 1 kHz. The operator was a held-out demonstration, retimed to the learned "
          "cycle and replayed open loop (as in the paper's Sec. 4.2) slower, at the learned pace and "
          "faster. In the agent-synchronized mode the agent re-estimates its clock from the operator's axes "
          "every 20 ms (Table 1); its clock should run slower for a slow operator and faster for a fast one. "
          "The last row is human-synchronized at the fast speed: the agent keeps its own pace, and an "
          "open-loop operator does not wait for it.</p>")
    p.add("<table><tr><th>run</th><th>operator axes</th><th>speed</th><th>autonomous after</th>"
          "<th>holes inserted</th><th>collisions</th><th>time (s)</th><th>clock slope / learned</th></tr>")
    for c in cases:
        k = c["label"]
        p.add(f"<tr><td>{k}</td><td>{', '.join(c['operator_axes'])}</td><td>{num(c['speed'])}</td>"
              f"<td>{num(c['autonomous_after'])}</td><td>{p.v(f'shared_teleoperation.{k}.holes_inserted')}</td>"
              f"<td>{p.v(f'shared_teleoperation.{k}.collisions')}</td>"
              f"<td>{p.v(f'shared_teleoperation.{k}.execution_time')}</td>"
              f"<td>{p.v(f'shared_teleoperation.{k}.clock.relative_slope')}</td></tr>")
    p.add("</table>")
    p.add('<p><img src="clock.png" alt="clock signals"></p>')
    p.add("<p>" + " ".join(f'<img src="run_{c["label"]}.png" alt="run {c["label"]}">' for c in cases) + "</p>")
    agent_cases = [c["label"] for c in cases if not c["label"].startswith("human")]
    ok = [k for k in agent_cases if s[k]["success"]]
    bad = [k for k in agent_cases if not s[k]["success"]]
    text = f"{len(ok)} of {len(agent_cases)} agent-synchronized runs inserted every hole without a collision"
    text += "." if not bad else f"; not: {', '.join(bad)}."
    slow, fast, normal = (s[k]["clock"]["relative_slope"] for k in ("slow", "fast", "normal"))
    text += (f" The clock followed the operator: {num(slow)} of the learned pace at 0.5x, {num(normal)} at 1x "
             f"and {num(fast)} at 2x.")
    hs = s.get("human-sync-fast")
    if hs is not None:
        text += (f" Human-synchronized at 2x: {num(hs['collisions'])} collision(s) and "
                 f"{len(hs['missed_holes'])} missed hole(s), clock at {num(hs['clock']['relative_slope'])} "
                 f"of the learned pace.")
    p.add(f"<p class='conclusion'>{text}</p>")


def _study(p: _Page) -> None:
    sm = p.m["study"]["summary"]
    st = p.m["settings"]
    p.add("<h2>3. A simulated user study (Figs. 10–11)</h2>")
    p.add(f"<p>{st['study_subjects']} simulated subjects, {st['study_trials']} trials per mode. Each subject "
          "sees the slave through a camera with a perspective bias and a slowly drifting error, reacts with "
          "a delay, feels the contact force, and retries or gives a hole up. In the shared modes the subject "
          "drives y only and the agent drives x and z. Execution time is the time to finish the cycle; "
          "collisions count contact episodes between the peg and the plate (walls and bottoms included).</p>")
    p.add("<table><tr><th>mode</th><th>time mean (s)</th><th>min</th><th>max</th><th>collisions mean</th>"
          "<th>min</th><th>max</th><th>missed holes mean</th><th>min</th><th>max</th></tr>")
    for mode in sm:
        cells = []
        for meas in ("execution_time", "collisions", "missed_holes"):
            for stat in ("mean", "min", "max"):
                cells.append(f"<td>{p.v(f'study.summary.{mode}.{meas}.{stat}')}</td>")
        p.add(f"<tr><td>{MODE_LABELS.get(mode, mode)}</td>{''.join(cells)}</tr>")
    p.add("</table>")
    p.add('<p><img src="study_time.png" alt="execution time"> '
          '<img src="study_errors.png" alt="collisions and missed holes"></p>')
    fastest = min(sm, key=lambda k: sm[k]["execution_time"]["mean"])
    slowest = max(sm, key=lambda k: sm[k]["execution_time"]["mean"])
    fewest = min(sm, key=lambda k: (sm[k]["missed_holes"]["mean"], sm[k]["collisions"]["mean"]))
    paper = fastest == "agent-sync" and fewest == "agent-sync" and slowest == "human-only"
    text = (f"Fastest: {MODE_LABELS[fastest]}; slowest: {MODE_LABELS[slowest]}; fewest missed holes "
            f"(then collisions): {MODE_LABELS[fewest]}. ")
    text += ("This is the paper's ordering." if paper else
             "This differs from the paper's ordering (agent-synchronized fastest with the fewest missed holes, "
             "human-only slowest) where named above: the simulated subject is a model, with no cost for "
             "coordinating three axes and a bias it learns after the first hole.")
    p.add(f"<p class='conclusion'>{text}</p>")


def _parameters(p: _Page) -> None:
    st = p.m["settings"]
    p.add("<h2>Parameters and versions</h2><table>")
    rows = [("seed", "seed", ""), ("GMM components K", "K", ""), ("samples per demo n", "n_samples", ""),
            ("EM iterations", "em_iterations", ""), ("learned cycle (s)", "learned_period", ".2f"),
            ("window N", "N", ""), ("start samples N2", "N2", ""), ("δ", "delta", ".1e"), ("Δ", "Delta", ".1e"),
            ("σ_s", "sigma_s", ".3f"), ("look-back (samples)", "lookback", ""), ("min gain (nats)", "min_gain", ".1f"),
            ("re-estimation period (s)", "reestimation_period", ".3f"),
            ("tracking threshold (mm)", "tracking_threshold", ".1f"),
            ("velocity limit (mm/s)", "velocity_limit", ".0f")]
    for label, key, fmt in rows:
        p.add(f"<tr><td>{label}</td><td>{p.v(f'settings.{key}', fmt)}</td></tr>")
    p.add("</table><p>" + ", ".join(f"{html.escape(k)} {html.escape(v)}" for k, v in st["versions"].items()) + "</p>")
    t = p.m["timings"]
    p.add("<p>Time per step (s): " + ", ".join(f"{html.escape(k)} {p.v(f'timings.{k}', '.1f')}" for k in t) + "</p>")


def _real_motion(p: _Page) -> None:
    rm = p.m.get("real_motion")
    if rm is None:
        return
    p.add("<h2>4. Real human motion: LASA handwriting</h2>")
    if not rm.get("available"):
        p.add(f"<p>Skipped: {html.escape(rm.get('note', ''))}</p>")
        return
    shapes = rm["shapes"]
    p.add(f"<p>Handwriting that nobody on this project recorded: {len(shapes)} shapes of the LASA "
          f"dataset, the first {p.v('real_motion.demos', '')} demonstrations of each, every one re-timed into an "
          "asynchronous demonstration (a random monotone warp of its pace and two hesitations, seed "
          f"{p.v('real_motion.seed', '')}). Each method learned a discrete primitive and reproduced it from "
          "the demonstrations' mean start, once with their mean goal given and once from the start alone. "
          "The reproduction is scored by its Chamfer distance (symmetric mean closest-point distance) to "
          "the demonstrations' mean shape (the demonstrations averaged at equal true progress), in % of "
          "the shape's extent, against two floors from the same demonstrations: their DTW average and "
          "the median single demonstration. <code>bench/lasa.py</code> runs all 26 shapes.</p>")
    methods = list(next(iter(shapes.values()))["methods"])
    p.add("<table><tr><th>shape</th><th>DTW average (%)</th><th>median demo (%)</th>"
          + "".join(f"<th>{m} (%)</th>" for m in methods)
          + "".join(f"<th>{m} end error, goal given / start alone (%)</th>" for m in methods) + "</tr>")
    for sh in shapes:
        k = f"real_motion.shapes.{sh}"
        cells = [p.v(f"{k}.dtw_average_percent"), p.v(f"{k}.median_demo_percent")]
        cells += [p.v(f"{k}.methods.{m}.chamfer_percent") for m in methods]
        cells += [f"{p.v(f'{k}.methods.{m}.end_error_percent', '.3f')} / "
                  f"{p.v(f'{k}.methods.{m}.end_error_start_only_percent', '.3f')}" for m in methods]
        p.add(f"<tr><td>{html.escape(sh)}</td>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    p.add("</table>")
    p.add('<p><img src="real_motion.png" alt="LASA shapes: demonstrations, their mean and the reproductions"></p>')
    parts = []
    for sh, r in shapes.items():
        em = r["methods"]["em"]["chamfer_percent"]
        base = {m: r["methods"][m]["chamfer_percent"] for m in methods if m != "em"}
        best = min(base, key=base.__getitem__)
        ratio = r["methods"]["em"]["ratio_to_dtw_average"]
        rel = "at least as close as" if em <= base[best] else "<b>farther</b> than"
        within = "within" if ratio <= 2 else "<b>beyond</b>"
        below = "below" if em <= r["median_demo_percent"] else "<b>above</b>"
        parts.append(f"{html.escape(sh)}: the EM is {rel} the better DTW baseline ({best}), {num(ratio)}x "
                     f"the DTW average ({within} the 2x target) and {below} the median demonstration")
    ends = [max(r["methods"][m]["end_error_percent"], r["methods"][m]["end_error_start_only_percent"])
            for r in shapes.values() for m in methods]
    ok = "every" if max(ends) <= 1.0 else "<b>not every</b>"
    p.add(f"<p class='conclusion'>{'; '.join(parts)}. {ok.capitalize() if ok == 'every' else ok} rollout ends "
          f"within 1 % of the extent of the goal (largest: {num(max(ends), '.3f')} %).</p>")


CSS = ("body{font-family:system-ui,sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;line-height:1.45;"
       "color:#222}\n"
       "table{border-collapse:collapse;margin:0.8rem 0}"
       "td,th{border:1px solid #ccc;padding:0.25rem 0.55rem;text-align:right}\n"
       "td:first-child,th:first-child{text-align:left}img{max-width:100%;vertical-align:top}\n"
       ".conclusion{background:#f3f6fa;border-left:4px solid #0072B2;padding:0.5rem 0.8rem}")


def render(metrics: dict[str, Any]) -> str:
    """The report page for the main job's metrics (:meth:`DemoResult.metrics`)."""
    p = _Page(metrics)
    p.add("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>teleprim report</title>"
          f"<style>{CSS}</style></head><body>")
    p.add("<h1>teleprim: asynchronous demonstrations to a shared-teleoperation agent</h1>")
    p.add("<p>A reproduction, on synthetic data, of Pervez, Latifee, Ryu and Lee, <i>Motion encoding with "
          "asynchronous trajectories of repetitive teleoperation tasks and its extension to human-agent "
          "shared teleoperation</i>. Every number below was measured in this run (seed "
          f"{p.v('settings.seed', '')}); all of them are in <code>metrics.json</code>.</p>")
    _comparison(p)
    _sharing(p)
    _study(p)
    _real_motion(p)
    _parameters(p)
    p.add("</body></html>")
    return "\n".join(p.parts) + "\n"


__all__ = ["lookup", "num", "render"]

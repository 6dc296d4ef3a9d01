"""The paper's Fig. 9 cases across seeds and generator settings: does agent-synchronized
sharing insert every hole, and does its clock follow the operator's pace?

Run: ``python bench/sharing_quality.py [--settings default,tune,held] [--seeds 0-9] [--workers 2]``

For each seed: learn from 4 synthetic demos; the operator replays a fifth, held-out demo
in the MuJoCo rig. Cases (operator axes, replay speed, autonomy switch): y at 1x; x,y at
0.5x; y,z at 2x; y at 1x with autonomy from half-way; y alone at 0.5x and at 2x.

Generator settings (``teleprim.data.synth``'s module constants, set for the draw only):

``default``
    The generator as it is, the operator's demo retimed to the learned cycle (0.5x and 2x
    relative to the learned pace): the setting the tests and the former bench used.
``tune``
    What the clock's changes were tuned on: durations 8-26 s, hesitations 0.5-2 s, the
    operator at its own recorded pace (not the learned one), carrying 10 % higher.
``held``
    Held out, never looked at while tuning: durations 6.5-30 s, hesitations 1-2.8 s, a
    stronger speed trend (1.5), segment factors 0.5-2, 60 Hz sampling, the operator at its
    own pace and carrying 20 % higher; seeds from 100 on.
``hard``
    Held out: the paper's hard case (:mod:`teleprim.data.synth_hard`, docs/hardcase.md):
    the model learns from 4 inconsistent demos (missed attempts, skipped dwells, carrying
    heights that change from hole to hole, overshoots and corrections); the operator replays
    a fifth hard demo, drawn with ``P_MISS = 0`` (a missed attempt is a plate contact by the
    operator's own hand, which no clock can prevent), at its own pace; seeds from 200 on.

Printed per run: holes, collisions, and the clock's slope over the operator's pace (one
cycle over the replay's duration); then a table per case and setting.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from teleprim import learn
from teleprim.data import synth, synth_hard
from teleprim.data.demos import Demo
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session

#: (operator axes, replay speed, autonomy from this fraction of the run)
CASES = ((("y",), 1.0, None), (("x", "y"), 0.5, None), (("y", "z"), 2.0, None), (("y",), 1.0, 0.5),
         (("y",), 0.5, None), (("y",), 2.0, None))

SETTINGS = {
    "default": {"constants": {}, "rate": 100.0, "own_pace": False, "carry": 1.0, "seed0": 0},
    "tune": {"constants": {"DURATION_RANGE": (8.0, 26.0), "HESITATION_RANGE": (0.5, 2.0)},
             "rate": 100.0, "own_pace": True, "carry": 1.1, "seed0": 50},
    "held": {"constants": {"DURATION_RANGE": (6.5, 30.0), "HESITATION_RANGE": (1.0, 2.8), "TREND": 1.5,
                           "SEGMENT_FACTOR_RANGE": (0.5, 2.0)},
             "rate": 60.0, "own_pace": True, "carry": 1.2, "seed0": 100},
    "hard": {"constants": {}, "rate": 100.0, "own_pace": True, "carry": 1.0, "seed0": 200, "hard": True},
}


def seeds_arg(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def retimed(demo: Demo, duration: float) -> Demo:
    t = demo.t - demo.t[0]
    return Demo(t=t * duration / t[-1], X=demo.X, names=demo.names, source=demo.source + "-retimed")


@contextlib.contextmanager
def generator_constants(values: dict):
    """Set ``teleprim.data.synth``'s module constants for the duration of a draw."""
    old = {k: getattr(synth, k) for k in values}
    try:
        for k, v in values.items():
            setattr(synth, k, v)
        yield
    finally:
        for k, v in old.items():
            setattr(synth, k, v)


def make_case_data(setting: str, seed: int):
    """Dataset, model and the operator's recording for one seed of one setting."""
    cfg = SETTINGS[setting]
    if cfg.get("hard"):
        ds = synth_hard.synthesize_hard(4, seed=seed, rate=cfg["rate"])
        old = synth_hard.P_MISS
        try:  # the operator's own draw (another stream of the seed), without missed attempts
            synth_hard.P_MISS = 0.0
            op = synth_hard.synthesize_hard(1, seed=seed + 10_000, rate=cfg["rate"]).demos[0]
        finally:
            synth_hard.P_MISS = old
    else:
        with generator_constants(cfg["constants"]):
            ds = synth.synthesize(5, seed=seed, rate=cfg["rate"])
        op = ds.demos[4]
    model = learn(ds.demos[:4], kind="rhythmic")
    if not cfg["own_pace"]:
        op = retimed(op, model.phase.duration)
    else:
        op = Demo(t=op.t - op.t[0], X=op.X, names=op.names, source=op.source)
    if cfg["carry"] != 1.0:
        X = op.X.copy()
        X[:, 1] = np.where(X[:, 1] > 0, X[:, 1] * cfg["carry"], X[:, 1])  # higher above the plate
        op = Demo(t=op.t, X=X, names=op.names, source=op.source + "-higher")
    return ds, model, op


def run_seed(job):
    setting, seed, options = job
    ds, model, op = make_case_data(setting, seed)
    rows = []
    for axes, speed, auto in CASES:
        r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, speed), axes, autonomous_after=auto,
                        agent_options=options)
        m = r.metrics()
        duration = (op.t[-1] - op.t[0]) / speed
        slope = m["clock"]["slope"]
        rows.append({"setting": setting, "seed": seed, "axes": ",".join(axes), "speed": speed, "auto": auto,
                     "holes": m["holes_inserted"], "collisions": m["collisions"], "success": m["success"],
                     "slope_ratio": None if auto else slope / (2 * np.pi / duration),
                     "learned_ratio": (op.t[-1] - op.t[0]) / model.phase.duration})
    return rows


def label(axes: str, speed: float, auto) -> str:
    return f"{axes} x{speed:g}" + (" auto@0.5" if auto else "")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--settings", default="default,held")
    ap.add_argument("--seeds", type=seeds_arg, default=seeds_arg("0-9"),
                    help="offsets added to each setting's first seed (default 0, tune 50, held 100, hard 200)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--option", action="append", default=[],
                    help="agent option KEY=VALUE (JSON value), e.g. velocity_evidence=0")
    ap.add_argument("--json", help="write every row to this file")
    args = ap.parse_args()
    options = {}
    for o in args.option:
        k, v = o.split("=", 1)
        options[k] = json.loads(v)
    settings = args.settings.split(",")
    jobs = [(s, SETTINGS[s]["seed0"] + k, options) for s in settings for k in args.seeds]
    t0 = time.perf_counter()
    rows = []
    print("setting  seed  case              holes          coll  slope/operator   (recording / learned cycle)")
    pool = ProcessPoolExecutor(args.workers) if args.workers > 1 else None
    results = pool.map(run_seed, jobs) if pool else map(run_seed, jobs)
    for res in results:  # printed as each seed finishes
        for r in res:
            rows.append(r)
            sr = "   -" if r["slope_ratio"] is None else f"{r['slope_ratio']:.2f}"
            print(f"{r['setting']:8s} {r['seed']:4d}  {label(r['axes'], r['speed'], r['auto']):16s}  "
                  f"{r['holes']!s:14s} {r['collisions']:3d}   {sr:>5s}  {'ok' if r['success'] else 'FAIL'}"
                  f"   ({r['learned_ratio']:.2f})", flush=True)
    if pool:
        pool.shutdown()
    print()
    print("| setting | case | all holes, no collision | collisions (total) "
          "| slope / operator's pace: median [min, max] |")
    print("|---|---|---|---|---|")
    for s in settings:
        for axes, speed, auto in CASES:
            sel = [r for r in rows if r["setting"] == s and r["axes"] == ",".join(axes) and r["speed"] == speed
                   and r["auto"] == auto]
            ok = sum(r["success"] for r in sel)
            coll = sum(r["collisions"] for r in sel)
            sl = [r["slope_ratio"] for r in sel if r["slope_ratio"] is not None]
            sls = f"{np.median(sl):.2f} [{min(sl):.2f}, {max(sl):.2f}]" if sl else "-"
            print(f"| {s} | {label(','.join(axes), speed, auto)} | {ok}/{len(sel)} | {coll} | {sls} |")
        sel = [r for r in rows if r["setting"] == s]
        within = [abs(r["slope_ratio"] - 1) <= 0.1 for r in sel if r["slope_ratio"] is not None]
        print(f"| {s} | all | {sum(r['success'] for r in sel)}/{len(sel)} | {sum(r['collisions'] for r in sel)} | "
              f"{sum(within)}/{len(within)} within 10 % |")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()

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
cycle over the replay's duration; in brackets the clock's least-squares slope against the
operator's true phase, :func:`fitted_slope`), the clock's largest error against the operator's true phase
and, at the first peg-plate contact, the true progress, the clock's error there and what the
operator's recording was doing; then a table per case and setting.

Per seed and replay speed the recording is also replayed *alone*, on every axis, through the
rig (``human-only``, no agent: :func:`alone_succeeds`). A recording that fails alone outruns the
rig's velocity limit on the operator's own axis (``(alone: FAIL)`` in its rows); the tables
count successes over all runs and, beside them, over the runs whose recording alone succeeds.
Success itself is not redefined.

``--clock oracle`` runs the same agent on a diagnostic clock handed the operator's true phase
(:class:`teleprim.sharing.clock.TrueProgressClock`, not an estimator): the failures it shares
are not the clock's (docs/held_out_clock.md).

``--operator`` is what drives the operator's axes: ``replay`` (the default, the main table),
``limited`` (the replay slowed, per case, so that its own axes stay within the rig's velocity
limit: what an operator does whose master cannot follow the recording) or ``reactive``
(:class:`teleprim.sim.operators.ReactiveOperator`, a closed-loop operator at its own pace that
waits for the agent; the case's speed does not apply and there is no slope). Those two answer
what a real operator would do in the cases no clock can save; they are reported on their own,
success is not redefined.

``--lead-in SECONDS`` starts the operator where the study's simulated subjects start, at the
model's start position, and moves it there to the recording's first sample over that many
seconds of the recording's time (a minimum-jerk move, its true progress held at the
recording's first), then replays the recording. The recordings themselves all start at their
carry and first move down; a subject that starts at the model's start height first *rises* to
its own carry, which is what cost the study's data set 4 its holes (docs/held_out_clock.md
section 9). 0 (the default): the recording alone, as before. The slope then counts the lead-in
as part of the replay.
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
from teleprim.sharing.clock import TrueProgressClock, reference_progress_map
from teleprim.sharing.loop import VELOCITY_LIMIT
from teleprim.sim.operators import ReactiveOperator, ReplayOperator, Subject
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


def cases_arg(text: str) -> tuple:
    """``--cases``: indices into :data:`CASES` (``0,3``)."""
    try:
        picked = tuple(CASES[int(k)] for k in text.split(","))
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(f"cases are indices 0-{len(CASES) - 1}, comma-separated: {text!r}") from None
    return picked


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
    """Dataset, model, the operator's recording and its true progress (per sample) for one
    seed of one setting."""
    cfg = SETTINGS[setting]
    if cfg.get("hard"):
        ds = synth_hard.synthesize_hard(4, seed=seed, rate=cfg["rate"])
        old = synth_hard.P_MISS
        try:  # the operator's own draw (another stream of the seed), without missed attempts
            synth_hard.P_MISS = 0.0
            op_ds = synth_hard.synthesize_hard(1, seed=seed + 10_000, rate=cfg["rate"])
            op, op_progress = op_ds.demos[0], op_ds.progress[0]
        finally:
            synth_hard.P_MISS = old
    else:
        with generator_constants(cfg["constants"]):
            ds = synth.synthesize(5, seed=seed, rate=cfg["rate"])
        op, op_progress = ds.demos[4], ds.progress[4]
    model = learn(ds.demos[:4], kind="rhythmic")
    if not cfg["own_pace"]:
        op = retimed(op, model.phase.duration)
    else:
        op = Demo(t=op.t - op.t[0], X=op.X, names=op.names, source=op.source)
    if cfg["carry"] != 1.0:
        X = op.X.copy()
        X[:, 1] = np.where(X[:, 1] > 0, X[:, 1] * cfg["carry"], X[:, 1])  # higher above the plate
        op = Demo(t=op.t, X=X, names=op.names, source=op.source + "-higher")
    return ds, model, op, np.asarray(op_progress, dtype=float)


def with_lead_in(op: Demo, progress: np.ndarray, start: np.ndarray, seconds: float) -> tuple[Demo, np.ndarray]:
    """``op`` preceded by a minimum-jerk move from ``start`` to its first sample, lasting
    ``seconds`` at the recording's own sampling interval; the move's true progress is the
    recording's first."""
    if seconds <= 0:
        return op, progress
    dt = float(np.median(np.diff(op.t)))
    n = max(2, int(round(seconds / dt)))
    tau = np.arange(n) / n  # the recording's first sample follows at tau = 1
    shape = tau**3 * (10 - 15 * tau + 6 * tau**2)
    X_in = np.asarray(start, float)[None, :] + shape[:, None] * (op.X[0] - np.asarray(start, float))[None, :]
    t = np.concatenate([np.arange(n) * dt, op.t - op.t[0] + n * dt])
    X = np.vstack([X_in, op.X])
    return (Demo(t=t, X=X, names=op.names, source=op.source + "-lead-in"),
            np.concatenate([np.full(n, progress[0]), progress]))


def oracle_for(ds, model, op: Demo, op_progress: np.ndarray, speed: float) -> TrueProgressClock:
    """The clock handed the operator replay's true phase (generator's progress, mapped onto
    the model's clock through its reference demo)."""
    ref = int(model.training.recorded("reference"))
    nominal, up = reference_progress_map(model, ds.demos[ref].t, ds.progress[ref])
    return TrueProgressClock.from_truth(model, op.t, op_progress, nominal, up, speed)


def doing(op: Demo, axes: tuple[str, ...], t_rec: float, threshold: float = 5.0) -> str:
    """What the operator's recording does at recording time ``t_rec`` (``y`` up/down, the
    travel on x/z, or hovering), and whether those motions are on the operator's axes."""
    V = np.gradient(op.X, op.t, axis=0)
    v = np.array([np.interp(t_rec, op.t, V[:, j]) for j in range(op.X.shape[1])])
    parts = []
    iy = list(op.names).index("y")
    if v[iy] < -threshold:
        parts.append("lowering")
    elif v[iy] > threshold:
        parts.append("lifting")
    moving = [n for j, n in enumerate(op.names) if j != iy and abs(v[j]) > threshold]
    if moving:
        parts.append("travel " + ",".join(moving))
    if not parts:
        parts.append("hover")
    seen = [n for n in op.names if n in axes and (n == "y" and abs(v[iy]) > threshold or n in moving)]
    return " + ".join(parts) + (f" (seen: {','.join(seen)})" if seen else " (nothing seen)")


def rig_speed(op: Demo, axes: tuple[str, ...], speed: float, limit: float = VELOCITY_LIMIT) -> float:
    """The replay speed, at most ``speed``, at which the recording's fastest motion on the
    operator's ``axes`` stays within 95 % of the rig's velocity ``limit``."""
    cols = [list(op.names).index(a) for a in axes]
    fastest = float(np.abs(np.gradient(op.X[:, cols], op.t, axis=0)).max())
    return speed if fastest <= 0 else min(speed, 0.95 * limit / fastest)


def make_operator(kind: str, ds, model, op: Demo, axes: tuple[str, ...], speed: float, seed: int):
    """The operator of one case (``--operator``) and the replay speed it runs at (None: its own)."""
    if kind == "reactive":
        return ReactiveOperator(ds.rig, model.names, Subject.draw(np.random.default_rng(seed))), None
    if kind == "limited":
        speed = rig_speed(op, axes, speed)
    return ReplayOperator(op, speed), speed


def alone_succeeds(model, rig, op: Demo, speed: float) -> bool:
    """Whether the operator's recording alone, replayed at ``speed`` on *every* axis through the
    rig (``human-only``: no agent), inserts every hole without a collision.

    Where it does not, the recording at that speed outruns the rig: in every such run of the
    held-out seeds traced so far the slave was over the hole it missed, and the operator's own
    y, limited to the rig's velocity, turned back up before the peg was 5 mm deep
    (docs/held_out_clock.md section 19). No agent changes the operator's axes, so a shared run
    of that case cannot be expected to succeed either."""
    r = run_session(model, "human-only", rig, ReplayOperator(op, speed), tuple(model.names))
    return bool(r.metrics()["success"])


def run_seed(job):
    setting, seed, options, clock, kind, lead_in, *rest = job
    cases = rest[0] if rest else CASES  # the record scripts of stops 25-29 pass six
    ds, model, op, op_progress = make_case_data(setting, seed)
    op, op_progress = with_lead_in(op, op_progress, np.array(model.start, float), lead_in)
    rows = []
    alone: dict[float, bool] = {}  # per replay speed: the recording alone through the rig
    for axes, case_speed, auto in cases:
        operator, speed = make_operator(kind, ds, model, op, axes, case_speed, seed)
        if speed is not None and speed not in alone:
            alone[speed] = alone_succeeds(model, ds.rig, op, speed)
        oracle = oracle_for(ds, model, op, op_progress, speed or 1.0)
        opts = {**options, "clock": oracle} if clock == "oracle" else options
        r = run_session(model, "agent-sync", ds.rig, operator, axes, autonomous_after=auto,
                        agent_options=opts)
        m = r.metrics()
        # The clock against the truth (fraction of a cycle), where the first contact began and
        # over the shared part of the run.
        shared = ~r.autonomous
        first, max_err, slope_ratio, fitted = None, None, None, None
        hit = np.flatnonzero(r.force > 0)
        if speed is not None:  # a replay: its true phase is known
            err = (r.s - oracle.truth(r.t)) / (2 * np.pi)
            err = (err + 0.5) % 1.0 - 0.5  # a whole cycle apart is the same phase
            if hit.size:
                i = int(hit[0])
                first = {"t": float(r.t[i]), "u": float(oracle.truth(r.t[i]) / (2 * np.pi)),
                         "err": float(err[i]), "shared": bool(shared[i]),
                         "doing": doing(op, axes, float(r.t[i]) * speed)}
            max_err = float(np.abs(err[shared]).max()) if shared.any() else None
            slope = m["clock"]["slope"]
            if not auto and slope is not None:
                slope_ratio = slope / (2 * np.pi / ((op.t[-1] - op.t[0]) / speed))
                fitted = fitted_slope(r.t, r.s, oracle.truth(r.t), shared & (r.t * speed <= op.t[-1] - op.t[0]))
        rows.append({"setting": setting, "seed": seed, "axes": ",".join(axes), "speed": case_speed, "auto": auto,
                     "operator": kind, "replay_speed": speed,
                     "holes": m["holes_inserted"], "collisions": m["collisions"], "success": m["success"],
                     "slope_ratio": slope_ratio, "fitted_slope": fitted,
                     "learned_ratio": (op.t[-1] - op.t[0]) / model.phase.duration,
                     "first_contact": first, "max_err": max_err,
                     "alone": None if speed is None else alone[speed]})
    return rows


def fitted_slope(t: np.ndarray, clock: np.ndarray, truth: np.ndarray, where: np.ndarray) -> float | None:
    """The clock's pace relative to the operator's: the least-squares slope of the clock
    against the operator's true phase over the cycles ``where`` (both unwrapped, radians).

    The end-to-end slope (``slope_ratio``) counts where the clock stands when the run ends
    against where it started; the lead parks the clock at the next cycle's first hole at the
    end of a recording (docs/held_out_clock.md section 16.5), a constant offset that reads as
    a pace 5-15 % too fast. The fit reads the pace over the whole run, and an operator's
    hesitations (the truth flat) weigh as the clock's own holds do."""
    sel = np.asarray(where, bool) & np.isfinite(clock) & np.isfinite(truth)
    if sel.sum() < 10 or np.ptp(truth[sel]) <= 0:
        return None
    return float(np.polyfit(truth[sel], clock[sel], 1)[0])


def contact_text(r: dict) -> str:
    fc = r["first_contact"]
    e = "" if r["max_err"] is None else f"  max|err| {r['max_err']:.3f}"
    if fc is None:
        return e
    return (f"{e}  first contact t {fc['t']:.2f} s, true u {fc['u']:.3f}, clock err {fc['err']:+.3f}"
            f"{'' if fc['shared'] else ' (autonomous)'}, {fc['doing']}")


def spread(values: list) -> str:
    """``median [min, max]`` of the values that are not None, or ``-``."""
    v = [x for x in values if x is not None]
    return f"{np.median(v):.2f} [{min(v):.2f}, {max(v):.2f}]" if v else "-"


def feasible_text(rows: list[dict]) -> str:
    """``successes/runs`` over the runs whose recording alone succeeds (:func:`alone_succeeds`),
    or ``-`` where no run says (the reactive operator)."""
    sel = [r for r in rows if r.get("alone")]
    if not any(r.get("alone") is not None for r in rows):
        return "-"
    return f"{sum(r['success'] for r in sel)}/{len(sel)}"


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
    ap.add_argument("--cases", type=cases_arg, default=CASES,
                    help="indices into the Fig. 9 cases, comma-separated (default all: "
                         + ", ".join(f"{k} {label(','.join(a), sp, au)}" for k, (a, sp, au) in enumerate(CASES)) + ")")
    ap.add_argument("--clock", choices=("estimator", "oracle"), default="estimator",
                    help="oracle: a diagnostic clock handed the operator's true phase (not an estimator)")
    ap.add_argument("--operator", choices=("replay", "limited", "reactive"), default="replay",
                    help="limited: the replay slowed to the rig's velocity limit; reactive: a closed-loop "
                         "operator at its own pace (reported on its own, not the main table)")
    ap.add_argument("--lead-in", type=float, default=0.0, metavar="SECONDS",
                    help="start the operator at the model's start position and move it to the recording's "
                         "first sample over this many seconds first (the study's subjects' start)")
    args = ap.parse_args()
    options = {}
    for o in args.option:
        k, v = o.split("=", 1)
        options[k] = json.loads(v)
    settings = args.settings.split(",")
    jobs = [(s, SETTINGS[s]["seed0"] + k, options, args.clock, args.operator, args.lead_in, args.cases)
            for s in settings for k in args.seeds]
    t0 = time.perf_counter()
    rows = []
    print("setting  seed  case              holes          coll  slope/operator (fitted)   (recording / learned cycle)")
    pool = ProcessPoolExecutor(args.workers) if args.workers > 1 else None
    results = pool.map(run_seed, jobs) if pool else map(run_seed, jobs)
    for res in results:  # printed as each seed finishes
        for r in res:
            rows.append(r)
            sr = "   -" if r["slope_ratio"] is None else f"{r['slope_ratio']:.2f}"
            fs = "   -" if r["fitted_slope"] is None else f"{r['fitted_slope']:.2f}"
            print(f"{r['setting']:8s} {r['seed']:4d}  {label(r['axes'], r['speed'], r['auto']):16s}  "
                  f"{r['holes']!s:14s} {r['collisions']:3d}   {sr:>5s} ({fs:>4s})  {'ok' if r['success'] else 'FAIL'}"
                  f"   ({r['learned_ratio']:.2f})"
                  + ("" if r["replay_speed"] in (None, r["speed"]) else f"  replayed at x{r['replay_speed']:.2f}")
                  + ("  (alone: FAIL)" if r["alone"] is False else "")
                  + contact_text(r), flush=True)
    if pool:
        pool.shutdown()
    print()
    print("| setting | case | all holes, no collision | of the runs whose recording alone succeeds "
          "| collisions (total) | slope / operator's pace: median [min, max] "
          "| fitted to the true phase: median [min, max] |")
    print("|---|---|---|---|---|---|---|")
    for s in settings:
        for axes, speed, auto in args.cases:
            sel = [r for r in rows if r["setting"] == s and r["axes"] == ",".join(axes) and r["speed"] == speed
                   and r["auto"] == auto]
            ok = sum(r["success"] for r in sel)
            coll = sum(r["collisions"] for r in sel)
            sls, fts = (spread([r[key] for r in sel]) for key in ("slope_ratio", "fitted_slope"))
            print(f"| {s} | {label(','.join(axes), speed, auto)} | {ok}/{len(sel)} | {feasible_text(sel)} | {coll} "
                  f"| {sls} | {fts} |")
        sel = [r for r in rows if r["setting"] == s]
        within, fit_within = ([abs(r[key] - 1) <= 0.1 for r in sel if r.get(key) is not None]
                              for key in ("slope_ratio", "fitted_slope"))
        print(f"| {s} | all | {sum(r['success'] for r in sel)}/{len(sel)} | {feasible_text(sel)} "
              f"| {sum(r['collisions'] for r in sel)} | "
              f"{sum(within)}/{len(within)} within 10 % | {sum(fit_within)}/{len(fit_within)} within 10 % |")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()

"""A simulated user study (Sec. 4.3 of the paper): subjects x trials x teleoperation modes.

Each simulated subject is a :class:`~teleprim.sim.operators.ReactiveOperator` with
parameters drawn by :meth:`~teleprim.sim.operators.Subject.draw` from
``np.random.default_rng([seed, subject])``. Each (subject, trial) pair gets one session seed
(from ``np.random.SeedSequence([seed, subject, trial])``) shared by all modes, so the modes
are compared on the same perception noise (common random numbers). Every trial is one
:func:`~teleprim.sim.session.run_session`; trials run in parallel over local processes.

Measures per trial (the paper's Figs. 10-11): execution time, collision episodes, holes
inserted and missed, success (all holes, no contact), and whether the operator finished its
cycle before ``max_time``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from teleprim import io as tio
from teleprim import schema as S
from teleprim.errors import TeleprimError
from teleprim.io import json_ready
from teleprim.learning.model import Primitive
from teleprim.sim.operators import ReactiveOperator, Subject
from teleprim.sim.rig import Rig
from teleprim.sim.session import (
    MAX_SESSION_STEPS,
    MODES,
    SessionResult,
    check_operator_axes,
    run_session,
)

STUDY_MODES = ("human-only", "human-sync", "agent-sync")
#: Largest study the command line accepts: a trial is about a second of computation per mode.
MAX_SUBJECTS = 1000
MAX_TRIALS = 100
#: Most worker processes (each holds a model, a MuJoCo slave and a copy of the interpreter).
MAX_WORKERS = 64
#: Measures summarised per mode.
MEASURES = ("execution_time", "collisions", "missed_holes")


def draw_subject(seed: int, subject: int) -> Subject:
    """Subject ``subject``'s parameters for study seed ``seed``."""
    return Subject.draw(np.random.default_rng([int(seed), int(subject)]))


def trial_seed(seed: int, subject: int, trial: int) -> int:
    """Session seed of one (subject, trial), shared by all modes."""
    return int(np.random.SeedSequence([int(seed), int(subject), int(trial)]).generate_state(1)[0])


def subject_dict(sub: Subject) -> dict[str, Any]:
    return {k: [float(x) for x in v] if isinstance(v, np.ndarray) else v for k, v in asdict(sub).items()}


@dataclass
class StudyResult:
    """Per-trial rows, per-mode and per-subject summaries, and a few kept sessions.

    Attributes
    ----------
    rows : list of dict
        One per (subject, trial, mode), ordered so: keys ``subject, trial, mode, seed,
        execution_time, collisions, n_inserted, missed_holes, success, finished``.
    summary : dict
        Per mode: ``n`` and, for each of ``execution_time, collisions, missed_holes``, a dict
        ``mean, min, max``; plus ``collisions_subject_max`` (the paper's Fig. 11 measure: each
        subject's largest collision count over its trials, averaged over subjects) and
        ``success_rate``, ``finished_rate``.
    per_subject : dict
        ``{mode: {subject: {measure: {mean, min, max}}}}``.
    sessions : dict
        ``{mode: SessionResult}``: the first trial of subject 0 per mode (for clock plots).
    subjects : list of dict
        Each subject's parameters.
    settings : dict
    wall_time : float
        Seconds the study took (not part of :meth:`to_json_dict`).
    """

    rows: list[dict[str, Any]]
    summary: dict[str, dict[str, Any]]
    per_subject: dict[str, dict[int, dict[str, dict[str, float]]]]
    sessions: dict[str, SessionResult] = field(default_factory=dict)
    subjects: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0

    @property
    def modes(self) -> tuple[str, ...]:
        return tuple(self.settings.get("modes", self.summary.keys()))

    def to_json_dict(self) -> dict[str, Any]:
        """Everything but the kept sessions' arrays (their metrics are included)."""
        return {
            "settings": self.settings,
            "subjects": self.subjects,
            "summary": self.summary,
            "per_subject": {m: {str(k): v for k, v in d.items()} for m, d in self.per_subject.items()},
            "rows": self.rows,
            "sessions": {m: r.metrics() for m, r in self.sessions.items()},
        }


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "min": float(a.min()), "max": float(a.max())}


def summarize(rows: Sequence[dict[str, Any]], modes: Sequence[str]) -> tuple[dict, dict]:
    """The per-mode summary and the per-subject summary of ``rows``."""
    summary: dict[str, dict[str, Any]] = {}
    per_subject: dict[str, dict[int, dict[str, dict[str, float]]]] = {}
    for mode in modes:
        mine = [r for r in rows if r["mode"] == mode]
        if not mine:
            continue
        s: dict[str, Any] = {"n": len(mine)}
        for m in MEASURES:
            s[m] = _stats([r[m] for r in mine])
        subjects = sorted({r["subject"] for r in mine})
        per_subject[mode] = {
            k: {m: _stats([r[m] for r in mine if r["subject"] == k]) for m in MEASURES} for k in subjects
        }
        s["collisions_subject_max"] = float(np.mean([per_subject[mode][k]["collisions"]["max"] for k in subjects]))
        s["success_rate"] = float(np.mean([r["success"] for r in mine]))
        s["finished_rate"] = float(np.mean([r["finished"] for r in mine]))
        summary[mode] = s
    return summary, per_subject


# --- one trial (in a worker or in-process) -------------------------------------------------
_WORKER: dict[str, Any] = {}


def _die_with_parent() -> None:
    """Linux: have the kernel send SIGTERM to this worker when its parent dies."""
    with contextlib.suppress(Exception):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent already died before prctl took effect
            os._exit(1)


def _copy_warning_filters(filters: list[tuple]) -> None:
    warnings.resetwarnings()
    for action, message, category, module, lineno in reversed(filters):
        # Patterns are compiled regexes or plain strings, depending on who added them.
        warnings.filterwarnings(action, getattr(message, "pattern", message) or "", category,
                                getattr(module, "pattern", module) or "", lineno)


def _init_worker(model_dict: dict, rig_dict: dict, errstate: dict | None = None,
                 filters: list[tuple] | None = None) -> None:
    # The parent handles Ctrl-C and ends the workers; a worker just dies on SIGTERM.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()
    # The parent's numeric guard (numpy error state, warnings as errors) holds here too.
    if errstate is not None:
        np.seterr(**errstate)
    if filters is not None:
        _copy_warning_filters(filters)
    _WORKER["model"] = Primitive.from_dict(model_dict)
    _WORKER["rig"] = Rig.from_dict(rig_dict)


def _end_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what has not started and terminate the workers."""
    with tio.shielded():
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            with contextlib.suppress(Exception):
                p.terminate()
        for p in procs:
            with contextlib.suppress(Exception):
                p.join(timeout=5)
                if p.is_alive():
                    p.kill()
                    p.join(timeout=5)


def _run_trial(task: dict[str, Any], model: Primitive | None = None, rig: Rig | None = None
               ) -> tuple[dict[str, Any], SessionResult | None]:
    model = model if model is not None else _WORKER["model"]
    rig = rig if rig is not None else _WORKER["rig"]
    op = ReactiveOperator(rig, model.names, task["subject_params"])
    res = run_session(model, task["mode"], rig, op, tuple(task["operator_axes"]), seed=task["seed"],
                      max_time=task["max_time"])
    ev = res.events
    row = {
        "subject": task["subject"], "trial": task["trial"], "mode": task["mode"], "seed": task["seed"],
        "execution_time": float(res.execution_time), "collisions": int(ev.collisions),
        "n_inserted": int(ev.n_inserted), "missed_holes": len(ev.missed_holes),
        "success": bool(ev.success), "finished": bool(op.done(res.execution_time)),
    }
    return row, (res if task["keep"] else None)


#: Most sessions of one study (subjects x trials x modes): a session takes about 1 s on this
#: 2-core machine, so the largest study runs for about 3 hours.
MAX_SESSIONS = 10_000


def run_study(model: Primitive, rig: Rig, subjects: int, trials: int = 4,
              modes: Sequence[str] = STUDY_MODES, operator_axes: Sequence[str] = ("y",), seed: int = 0,
              workers: int | None = None, progress: Callable[[int, int], None] | None = None,
              max_time: float | None = None) -> StudyResult:
    """Run ``subjects`` x ``trials`` x ``modes`` simulated sessions.

    Parameters
    ----------
    model : Primitive
    rig : Rig
    subjects, trials : int
    modes : sequence of {"human-only", "human-sync", "agent-sync"}
    operator_axes : sequence of str
        The operator's DOFs in the shared modes.
    seed : int
        Subject parameters come from ``default_rng([seed, subject])``, session seeds from
        ``SeedSequence([seed, subject, trial])``: the rows are a function of the arguments.
    workers : int, optional
        Local processes (default ``os.cpu_count()``); 1 runs in this process.
    progress : callable(done, total), optional
        Called after each trial.
    max_time : float, optional
        Per-session time limit (default :func:`run_session`'s).
    """
    subjects = int(S.argument("subjects", subjects, S.Number(1, MAX_SESSIONS, integer=True)))
    trials = int(S.argument("trials", trials, S.Number(1, MAX_SESSIONS, integer=True)))
    if isinstance(modes, str):
        raise TeleprimError(f"study: modes must be a list of modes, got {modes!r}")
    modes = tuple(modes)
    bad = [m for m in modes if m not in MODES or m == "autonomous"]
    if bad or not modes or len(set(modes)) != len(modes):
        raise TeleprimError(f"study: modes must be distinct, among human-only, human-sync, agent-sync, got {list(modes)}")
    if subjects * trials * len(modes) > MAX_SESSIONS:
        raise TeleprimError(f"study: {subjects} subjects x {trials} trials x {len(modes)} modes is more than the "
                            f"{MAX_SESSIONS} sessions allowed")
    if not isinstance(rig, Rig):
        raise TeleprimError(f"study: rig must be a Rig, got {type(rig).__name__}")
    operator_axes = check_operator_axes(operator_axes, tuple(model.names))
    if not operator_axes:
        raise TeleprimError("study: operator_axes must name at least one of the model's DOFs")
    seed = int(S.argument("seed (--seed)", seed, S.SEED))
    workers = (os.cpu_count() or 1) if workers is None else int(
        S.argument("workers", workers, S.Number(1, MAX_WORKERS, integer=True)))
    if max_time is not None:
        max_time = float(S.argument("max_time", max_time, S.Number(0, MAX_SESSION_STEPS * 1e-3, lo_open=True)))
    if progress is not None and not callable(progress):
        raise TeleprimError(f"study: progress must be a callable or None, got {type(progress).__name__}")
    subs = [draw_subject(seed, k) for k in range(subjects)]
    tasks = []
    for k in range(subjects):
        for j in range(trials):
            ts = trial_seed(seed, k, j)
            for mode in modes:
                tasks.append({"subject": k, "trial": j, "mode": mode, "seed": ts, "subject_params": subs[k],
                              "operator_axes": list(operator_axes), "max_time": max_time,
                              "keep": k == 0 and j == 0})
    total = len(tasks)
    out: list[tuple[dict[str, Any], SessionResult | None] | None] = [None] * total
    t0 = time.perf_counter()
    if workers == 1 or total == 1:
        for i, task in enumerate(tasks):
            out[i] = _run_trial(task, model, rig)
            if progress is not None:
                progress(i + 1, total)
    else:
        pool = ProcessPoolExecutor(max_workers=min(workers, total), initializer=_init_worker,
                                   initargs=(json_ready(model.to_dict()), rig.to_dict(), np.geterr(),
                                             list(warnings.filters)))
        try:
            futures = {pool.submit(_run_trial, task): i for i, task in enumerate(tasks)}
            for n, fut in enumerate(as_completed(futures), start=1):
                out[futures[fut]] = fut.result()
                if progress is not None:
                    progress(n, total)
        except BrokenProcessPool:
            _end_pool(pool)
            raise TeleprimError("study: a worker process died (killed, or out of memory?)") from None
        except BaseException:
            # An error, Ctrl-C or SIGTERM: no worker outlives the study.
            _end_pool(pool)
            raise
        pool.shutdown()
    rows = [o[0] for o in out]  # type: ignore[index]
    sessions = {o[0]["mode"]: o[1] for o in out if o is not None and o[1] is not None}
    summary, per_subject = summarize(rows, modes)
    settings = {"subjects": subjects, "trials": trials, "modes": list(modes), "operator_axes": list(operator_axes),
                "seed": int(seed), "max_time": max_time, "n_holes": rig.n_holes}
    return StudyResult(rows=rows, summary=summary, per_subject=per_subject, sessions=sessions,
                       subjects=[subject_dict(s) for s in subs], settings=settings,
                       wall_time=time.perf_counter() - t0)


__all__ = ["MEASURES", "STUDY_MODES", "StudyResult", "draw_subject", "run_study", "summarize", "trial_seed"]

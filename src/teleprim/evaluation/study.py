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

Statistics (:func:`study_statistics`) are taken over independent *units*, never over
trials: a subject's repeated trials share the person (and a data set's subjects share the
model), so they are averaged within the unit first. :func:`run_study` (one model) uses
subjects as units; :func:`run_dataset_study` (``teleprim study --datasets N``) learns a
model from each of N synthetic data sets, draws new subjects for each, and uses the data
sets as units: the subjects of one data set share its model, whose variation is what
changes the modes' ordering, so counting them as independent would understate the spread.
Per mode: mean, sd and the 95 % t interval of the unit means; per pair of modes: the paired
t-test (reported) and the Wilcoxon signed-rank test on them
(:mod:`teleprim.evaluation.statistics`).
"""

from __future__ import annotations

import contextlib
import os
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
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.evaluation.statistics import CI_LEVEL, describe, paired_test
from teleprim.interrupts import worker_signals
from teleprim.io import json_ready
from teleprim.learning.model import Primitive
from teleprim.sharing.clocks import DEFAULT_CLOCK, check_clock_settings, check_clock_values, clock_options
from teleprim.sim.operators import ReactiveOperator, Subject
from teleprim.sim.session import (
    MAX_SESSION_STEPS,
    MODES,
    SessionResult,
    check_operator_axes,
    run_session,
)
from teleprim.task.rig import Rig

STUDY_MODES = ("human-only", "human-sync", "agent-sync")
#: Largest study the command line accepts: a trial is about a second of computation per mode.
MAX_SUBJECTS = 1000
MAX_TRIALS = 100
#: Most worker processes (each holds a model, a MuJoCo slave and a copy of the interpreter).
MAX_WORKERS = 64
#: Measures summarised per mode.
MEASURES = ("execution_time", "collisions", "missed_holes")
#: Most synthetic data sets of one study (each is learned, 5-10 s of the EM on this machine).
MAX_DATASETS = 100
#: Demos per synthetic data set the model is learned from (one more is generated and held out).
DATASET_DEMOS = 4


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
    statistics : dict
        :func:`study_statistics` over the study's units (subjects, or data sets).
    datasets : list of dict
        Per synthetic data set (:func:`run_dataset_study`): its generator seed, study seed,
        K, learned period, held-out demo; empty for a study of one model.
    wall_time : float
        Seconds the study took (not part of :meth:`to_json_dict`).
    """

    rows: list[dict[str, Any]]
    summary: dict[str, dict[str, Any]]
    per_subject: dict[str, dict[Any, dict[str, dict[str, float]]]]
    sessions: dict[str, SessionResult] = field(default_factory=dict)
    subjects: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    statistics: dict[str, Any] = field(default_factory=dict)
    datasets: list[dict[str, Any]] = field(default_factory=list)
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
            "statistics": self.statistics,
            "datasets": self.datasets,
            "per_subject": {m: {str(k): v for k, v in d.items()} for m, d in self.per_subject.items()},
            "rows": self.rows,
            "sessions": {m: r.metrics() for m, r in self.sessions.items()},
        }


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "min": float(a.min()), "max": float(a.max())}


def _subject_key(row: dict[str, Any]) -> Any:
    """A subject's key: its index, or ``"D<d>S<k>"`` in a study over data sets (subject k of
    one data set is a different person from subject k of another)."""
    return f"D{row['dataset']}S{row['subject']}" if "dataset" in row else row["subject"]


def _unit_key(row: dict[str, Any], unit: str) -> Any:
    return row["dataset"] if unit == "dataset" else _subject_key(row)


def summarize(rows: Sequence[dict[str, Any]], modes: Sequence[str]) -> tuple[dict, dict]:
    """The per-mode summary and the per-subject summary of ``rows``."""
    summary: dict[str, dict[str, Any]] = {}
    per_subject: dict[str, dict[Any, dict[str, dict[str, float]]]] = {}
    for mode in modes:
        mine = [r for r in rows if r["mode"] == mode]
        if not mine:
            continue
        s: dict[str, Any] = {"n": len(mine)}
        for m in MEASURES:
            s[m] = _stats([r[m] for r in mine])
        subjects = sorted({_subject_key(r) for r in mine}, key=lambda k: (str(type(k)), k))
        per_subject[mode] = {
            k: {m: _stats([r[m] for r in mine if _subject_key(r) == k]) for m in MEASURES} for k in subjects
        }
        s["collisions_subject_max"] = float(np.mean([per_subject[mode][k]["collisions"]["max"] for k in subjects]))
        s["success_rate"] = float(np.mean([r["success"] for r in mine]))
        s["finished_rate"] = float(np.mean([r["finished"] for r in mine]))
        summary[mode] = s
    return summary, per_subject


def unit_means(rows: Sequence[dict[str, Any]], modes: Sequence[str], unit: str = "subject"
               ) -> tuple[list[Any], dict[str, dict[str, np.ndarray]]]:
    """Each unit's mean of every measure per mode.

    Parameters
    ----------
    rows : sequence of dict
        Trial rows (:attr:`StudyResult.rows`).
    modes : sequence of str
    unit : {"subject", "dataset"}

    Returns
    -------
    units : list
        The units, sorted; the same for every mode.
    means : dict
        ``{mode: {measure: array (n_units,)}}``, in the order of ``units``.

    Raises
    ------
    TeleprimError
        If a unit lacks a mode (the pairing would be broken).
    """
    if unit not in ("subject", "dataset"):
        raise TeleprimError(f"study: unit must be 'subject' or 'dataset', got {unit!r}")
    groups: dict[tuple[str, Any], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["mode"], _unit_key(r, unit)), []).append(r)
    units = sorted({k for (_, k) in groups}, key=lambda k: (str(type(k)), k))
    means: dict[str, dict[str, np.ndarray]] = {}
    for mode in modes:
        missing = [k for k in units if (mode, k) not in groups]
        if missing:
            raise TeleprimError(f"study: {unit} {missing[0]} has no {mode} trial")
        means[mode] = {m: np.array([np.mean([r[m] for r in groups[(mode, k)]]) for k in units], float)
                       for m in MEASURES}
    return units, means


def study_statistics(rows: Sequence[dict[str, Any]], modes: Sequence[str], unit: str = "subject",
                     level: float = CI_LEVEL) -> dict[str, Any]:
    """Statistics of a study over its independent units.

    Parameters
    ----------
    rows : sequence of dict
        Trial rows.
    modes : sequence of str
    unit : {"subject", "dataset"}
        What is independent: a subject (its trials averaged), or a data set (its subjects'
        trials averaged).
    level : float
        Confidence level.

    Returns
    -------
    dict
        ``unit``, ``n_units``, ``units``, ``level``, ``reported_test`` (``"paired t"``);
        ``per_unit``: ``{mode: {measure: [mean per unit]}}``; ``modes``: ``{mode: {measure:
        describe(...)}}``; ``pairs``: ``{"A vs B": {"a", "b", measure: paired_test(A, B)}}``
        for every pair of modes in the given order (differences are A - B); ``ordering``:
        ``{measure: {"by_mean": modes from lowest mean, "means": {mode: mean}, "lowest_in_units":
        {mode: units where it is lowest or tied}}}``.
    """
    modes = tuple(modes)
    units, means = unit_means(rows, modes, unit)
    out: dict[str, Any] = {"unit": unit, "n_units": len(units), "units": list(units), "level": level,
                           "reported_test": "paired t",
                           "per_unit": {mo: {m: v.tolist() for m, v in d.items()} for mo, d in means.items()},
                           "modes": {mo: {m: describe(means[mo][m], level) for m in MEASURES} for mo in modes},
                           "pairs": {}, "ordering": {}}
    for i, a in enumerate(modes):
        for b in modes[i + 1:]:
            out["pairs"][f"{a} vs {b}"] = {"a": a, "b": b, **{m: paired_test(means[a][m], means[b][m], level)
                                                              for m in MEASURES}}
    for m in MEASURES:
        table = np.stack([means[mo][m] for mo in modes])  # (modes, units)
        lowest = np.isclose(table, table.min(axis=0), rtol=0, atol=1e-12)
        order = sorted(modes, key=lambda mo: float(means[mo][m].mean()))
        out["ordering"][m] = {"by_mean": order, "means": {mo: float(means[mo][m].mean()) for mo in order},
                              "lowest_in_units": {mo: int(lowest[j].sum()) for j, mo in enumerate(modes)}}
    return out


# --- one trial (in a worker or in-process) -------------------------------------------------
_WORKER: dict[str, Any] = {}


def preload_before_fork() -> None:
    """Import the simulator in the parent before worker processes fork, so that they inherit it.

    Importing MuJoCo probes GLFW's version in a child process (the ``glfw`` package); a worker
    that did this itself and was ended mid-import by Ctrl-C would leave that child writing a
    traceback into a closed pipe on the user's terminal.
    """
    import teleprim.sim.mujoco.slave  # noqa: F401


def _copy_warning_filters(filters: list[tuple]) -> None:
    warnings.resetwarnings()
    for action, message, category, module, lineno in reversed(filters):
        # Patterns are compiled regexes or plain strings, depending on who added them.
        warnings.filterwarnings(action, getattr(message, "pattern", message) or "", category,
                                getattr(module, "pattern", module) or "", lineno)


def _init_worker(model_dicts: list[dict] | None, rig_dict: dict, errstate: dict | None = None,
                 filters: list[tuple] | None = None) -> None:
    worker_signals()
    # The parent's numeric guard (numpy error state, warnings as errors) holds here too.
    if errstate is not None:
        np.seterr(**errstate)
    if filters is not None:
        _copy_warning_filters(filters)
    _WORKER["models"] = [Primitive.from_dict(d) for d in model_dicts or []]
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


def _run_trial(task: dict[str, Any], models: Sequence[Primitive] | None = None, rig: Rig | None = None
               ) -> tuple[dict[str, Any], SessionResult | None]:
    models = models if models is not None else _WORKER["models"]
    model = models[task.get("dataset", 0)]
    rig = rig if rig is not None else _WORKER["rig"]
    op = ReactiveOperator(rig, model.names, task["subject_params"])
    res = run_session(model, task["mode"], rig, op, tuple(task["operator_axes"]), seed=task["seed"],
                      max_time=task["max_time"], agent_options=MODES[task["mode"]].agent_options(clock=task["clock"],
                                                                     clock_settings=task.get("clock_settings")))
    ev = res.events
    row = {
        "subject": task["subject"], "trial": task["trial"], "mode": task["mode"], "seed": task["seed"],
        "execution_time": float(res.execution_time), "collisions": int(ev.collisions),
        "n_inserted": int(ev.n_inserted), "missed_holes": len(ev.missed_holes),
        "success": bool(ev.success), "finished": bool(op.done(res.execution_time)),
    }
    if "dataset" in task:
        row = {"dataset": task["dataset"], **row}
    return row, (res if task["keep"] else None)


#: Most sessions of one study (data sets x subjects x trials x modes): a session takes about
#: 1 s on this 2-core machine, so the largest study runs for about 3 hours.
MAX_SESSIONS = 10_000


def check_modes(modes: Sequence[str]) -> tuple[str, ...]:
    """The study's modes, checked: distinct, each one with an operator (:data:`MODES`).

    Raises
    ------
    TeleprimError
        On anything else (a string instead of a list, an unknown or an operator-less mode).
    """
    if isinstance(modes, str):
        raise TeleprimError(f"study: modes must be a list of modes, got {modes!r}")
    modes = tuple(modes)
    bad = [m for m in modes if not isinstance(m, str) or m not in MODES or not MODES[m].needs_operator]
    if bad or not modes or len(set(modes)) != len(modes):
        raise TeleprimError(f"study: modes must be distinct, among human-only, human-sync, agent-sync, "
                            f"got {list(modes)}")
    return modes


def _check_rest(workers: int | None, max_time: float | None, progress: Any) -> tuple[int, float | None]:
    workers = (os.cpu_count() or 1) if workers is None else int(
        S.argument("workers", workers, S.Number(1, MAX_WORKERS, integer=True)))
    if max_time is not None:
        max_time = float(S.argument("max_time", max_time, S.Number(0, MAX_SESSION_STEPS * 1e-3, lo_open=True)))
    if progress is not None and not callable(progress):
        raise TeleprimError(f"study: progress must be a callable or None, got {type(progress).__name__}")
    return workers, max_time


def _check_clock(model: Primitive, modes: Sequence[str], operator_axes: Sequence[str], clock: str,
                 clock_settings: dict[str, Any] | None) -> dict[str, Any]:
    """``clock_settings`` checked by name, then by value (where agent-sync is a mode: its agent
    built once on ``model``, so a bad value fails here, not in every worker)."""
    clock_options(clock)
    if "agent-sync" not in modes:
        return check_clock_settings(clock_settings)
    return check_clock_values(model, operator_axes, clock, clock_settings)


def _tasks(seed: int, subs: Sequence[Subject], trials: int, modes: Sequence[str], operator_axes: Sequence[str],
           max_time: float | None, clock: str, dataset: int | None = None,
           clock_settings: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    tasks = []
    for k, sub in enumerate(subs):
        for j in range(trials):
            ts = trial_seed(seed, k, j)
            for mode in modes:
                task = {"subject": k, "trial": j, "mode": mode, "seed": ts, "subject_params": sub,
                        "operator_axes": list(operator_axes), "max_time": max_time, "clock": clock,
                        "clock_settings": clock_settings or {}, "keep": k == 0 and j == 0 and not dataset}
                if dataset is not None:
                    task["dataset"] = dataset
                tasks.append(task)
    return tasks


def _pool_map(fn: Callable[[Any], Any], items: Sequence[Any], workers: int,
              progress: Callable[[int, int], None] | None, initargs: tuple) -> list[Any]:
    """``[fn(item) for item in items]`` over local worker processes, in order; no worker
    outlives an error, Ctrl-C or SIGTERM."""
    total = len(items)
    out: list[Any] = [None] * total
    preload_before_fork()
    pool = ProcessPoolExecutor(max_workers=min(workers, total), initializer=_init_worker, initargs=initargs)
    try:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for n, fut in enumerate(as_completed(futures), start=1):
            out[futures[fut]] = fut.result()
            if progress is not None:
                progress(n, total)
    except BrokenProcessPool:
        _end_pool(pool)
        raise TeleprimError("study: a worker process died (killed, or out of memory?)") from None
    except BaseException:
        _end_pool(pool)
        raise
    pool.shutdown()
    return out


def _execute(tasks: list[dict[str, Any]], models: Sequence[Primitive], rig: Rig, workers: int,
             progress: Callable[[int, int], None] | None) -> list[tuple[dict[str, Any], SessionResult | None]]:
    total = len(tasks)
    if workers == 1 or total == 1:
        out = []
        for i, task in enumerate(tasks):
            out.append(_run_trial(task, models, rig))
            if progress is not None:
                progress(i + 1, total)
        return out
    initargs = ([json_ready(m.to_dict()) for m in models], rig.to_dict(), np.geterr(), list(warnings.filters))
    return _pool_map(_run_trial, tasks, workers, progress, initargs)


def run_study(model: Primitive, rig: Rig, subjects: int, trials: int = 4,
              modes: Sequence[str] = STUDY_MODES, operator_axes: Sequence[str] = ("y",), seed: int = 0,
              workers: int | None = None, progress: Callable[[int, int], None] | None = None,
              max_time: float | None = None, clock: str = DEFAULT_CLOCK,
              clock_settings: dict[str, Any] | None = None) -> StudyResult:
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
    clock : str
        The agent-synchronized mode's clock setting, a name in
        :data:`~teleprim.sharing.clocks.CLOCKS` (``"window"``: Table 1's, the paper's).
    clock_settings : dict, optional
        The clock's options over that setting's
        (:func:`~teleprim.sharing.clocks.check_clock_settings`), e.g. ``{"lead": 0.3}``;
        recorded in the settings.

    Returns
    -------
    StudyResult
        Its ``statistics`` use subjects as units (each subject's trials averaged).
    """
    subjects = int(S.argument("subjects", subjects, S.Number(1, MAX_SESSIONS, integer=True)))
    trials = int(S.argument("trials", trials, S.Number(1, MAX_SESSIONS, integer=True)))
    modes = check_modes(modes)
    if subjects * trials * len(modes) > MAX_SESSIONS:
        raise TeleprimError(f"study: {subjects} subjects x {trials} trials x {len(modes)} modes is more than the "
                            f"{MAX_SESSIONS} sessions allowed")
    if not isinstance(rig, Rig):
        raise TeleprimError(f"study: rig must be a Rig, got {type(rig).__name__}")
    operator_axes = check_operator_axes(operator_axes, tuple(model.names))
    if not operator_axes:
        raise TeleprimError("study: operator_axes must name at least one of the model's DOFs")
    seed = int(S.argument("seed", seed, S.SEED))
    workers, max_time = _check_rest(workers, max_time, progress)
    clock_settings = _check_clock(model, modes, operator_axes, clock, clock_settings)
    subs = [draw_subject(seed, k) for k in range(subjects)]
    tasks = _tasks(seed, subs, trials, modes, operator_axes, max_time, clock, clock_settings=clock_settings)
    t0 = time.perf_counter()
    out = _execute(tasks, [model], rig, workers, progress)
    rows = [o[0] for o in out]
    sessions = {o[0]["mode"]: o[1] for o in out if o[1] is not None}
    summary, per_subject = summarize(rows, modes)
    settings = {"subjects": subjects, "trials": trials, "modes": list(modes), "operator_axes": list(operator_axes),
                "seed": int(seed), "max_time": max_time, "clock": clock, "clock_settings": clock_settings,
                "n_holes": rig.n_holes, "unit": "subject"}
    return StudyResult(rows=rows, summary=summary, per_subject=per_subject, sessions=sessions,
                       subjects=[subject_dict(s) for s in subs], settings=settings,
                       statistics=study_statistics(rows, modes, "subject"),
                       wall_time=time.perf_counter() - t0)


def learn_dataset(data_seed: int, demos: int = DATASET_DEMOS) -> tuple[Primitive, dict[str, Any]]:
    """One synthetic data set of a study: ``demos + 1`` demos from ``teleprim synth``'s
    generator with ``data_seed``, a rhythmic model learned by the EM from the first
    ``demos``; the last demo is held out (as in ``teleprim demo``).

    Returns
    -------
    model : Primitive
    info : dict
        ``data_seed, demos, held_out, K, learned_period``.
    """
    from teleprim.data.synth import synthesize
    from teleprim.learning.learn import learn

    data = synthesize(demos + 1, seed=data_seed)
    model = learn(data.demos[:demos], kind="rhythmic", seed=data_seed)
    return model, {"data_seed": int(data_seed), "demos": int(demos), "held_out": data.demos[demos].source,
                   "K": int(model.training.recorded("components")), "learned_period": float(model.phase.duration)}


def _learn_task(data_seed: int) -> tuple[dict[str, Any], dict[str, Any]]:
    model, info = learn_dataset(data_seed)
    return json_ready(model.to_dict()), info


def run_dataset_study(datasets: int, subjects: int, trials: int = 4, modes: Sequence[str] = STUDY_MODES,
                      operator_axes: Sequence[str] = ("y",), seed: int = 0, data_seed: int = 0,
                      workers: int | None = None, progress: Callable[[str, int, int], None] | None = None,
                      max_time: float | None = None, clock: str = DEFAULT_CLOCK,
                      clock_settings: dict[str, Any] | None = None) -> StudyResult:
    """A study across ``datasets`` synthetic data sets, each with its own model and subjects.

    Data set ``d`` is :func:`learn_dataset` with generator seed ``data_seed + d``; its
    subjects and sessions are those of :func:`run_study` on its model with ``seed + d``
    (so every data set's rows can be reproduced with ``teleprim synth --seed``, ``teleprim
    learn`` and ``teleprim study --seed``). The units of :attr:`StudyResult.statistics` are
    the data sets: each one's subjects x trials averaged.

    Parameters
    ----------
    datasets : int
        Number of data sets, 1 to :data:`MAX_DATASETS` (the statistics need 2).
    subjects, trials, modes, operator_axes, workers, max_time, clock, clock_settings
        As :func:`run_study`.
    seed, data_seed : int
        First study seed and first generator seed; ``seed + datasets - 1`` and
        ``data_seed + datasets - 1`` must stay below 2^32.
    progress : callable(step, done, total), optional
        ``step`` is ``"learning"`` or ``"trials"``.

    Returns
    -------
    StudyResult
        Rows carry ``dataset``; ``datasets`` lists each data set's seeds, K and learned
        period; ``sessions`` are the first trial of subject 0 of data set 0.
    """
    datasets = int(S.argument("datasets", datasets, S.Number(1, MAX_DATASETS, integer=True)))
    subjects = int(S.argument("subjects", subjects, S.Number(1, MAX_SESSIONS, integer=True)))
    trials = int(S.argument("trials", trials, S.Number(1, MAX_SESSIONS, integer=True)))
    modes = check_modes(modes)
    if datasets * subjects * trials * len(modes) > MAX_SESSIONS:
        raise TeleprimError(f"study: {datasets} data sets x {subjects} subjects x {trials} trials x {len(modes)} "
                            f"modes is more than the {MAX_SESSIONS} sessions allowed")
    seed = int(S.argument("seed", seed, S.SEED))
    data_seed = int(S.argument("data_seed", data_seed, S.SEED))
    for name, first in (("seed", seed), ("data_seed", data_seed)):
        if first + datasets - 1 >= 2**32:
            raise ArgumentError(f"study: {name} + datasets - 1 must be below 2^32, got {first} + {datasets - 1}", name)
    workers, max_time = _check_rest(workers, max_time, progress)
    clock_options(clock)
    clock_settings = check_clock_settings(clock_settings)
    from teleprim.data.synth import synth_rig

    rig = synth_rig()
    # The generator's DOFs are the rig's axes.
    operator_axes = check_operator_axes(operator_axes, tuple(sorted((*rig.plane_axes, rig.insert_axis))))
    if not operator_axes:
        raise TeleprimError("study: operator_axes must name at least one of the model's DOFs")

    def tick(step: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda d, n: progress(step, d, n))

    t0 = time.perf_counter()
    seeds = [data_seed + d for d in range(datasets)]
    if workers == 1 or datasets == 1:
        learned = []
        for i, s in enumerate(seeds):
            learned.append(_learn_task(s))
            if progress is not None:
                progress("learning", i + 1, datasets)
    else:
        learned = _pool_map(_learn_task, seeds, workers, tick("learning"),
                            (None, rig.to_dict(), np.geterr(), list(warnings.filters)))
    models = [Primitive.from_dict(m) for m, _ in learned]
    _check_clock(models[0], modes, operator_axes, clock, clock_settings)
    infos = [{**info, "dataset": d, "study_seed": seed + d} for d, (_, info) in enumerate(learned)]
    learn_time = time.perf_counter() - t0
    subs = [[draw_subject(seed + d, k) for k in range(subjects)] for d in range(datasets)]
    tasks = [t for d in range(datasets)
             for t in _tasks(seed + d, subs[d], trials, modes, operator_axes, max_time, clock, d, clock_settings)]
    out = _execute(tasks, models, rig, workers, tick("trials"))
    rows = [o[0] for o in out]
    sessions = {o[0]["mode"]: o[1] for o in out if o[1] is not None}
    summary, per_subject = summarize(rows, modes)
    settings = {"datasets": datasets, "subjects": subjects, "trials": trials, "modes": list(modes),
                "operator_axes": list(operator_axes), "seed": int(seed), "data_seed": int(data_seed),
                "demos_per_dataset": DATASET_DEMOS, "max_time": max_time, "clock": clock,
                "clock_settings": clock_settings, "n_holes": rig.n_holes,
                "unit": "dataset", "learning_time": learn_time}
    return StudyResult(rows=rows, summary=summary, per_subject=per_subject, sessions=sessions,
                       subjects=[{"dataset": d, "subject": k, **subject_dict(s)}
                                 for d in range(datasets) for k, s in enumerate(subs[d])],
                       settings=settings, statistics=study_statistics(rows, modes, "dataset"), datasets=infos,
                       wall_time=time.perf_counter() - t0)


__all__ = ["MAX_DATASETS", "MEASURES", "STUDY_MODES", "StudyResult", "check_modes", "draw_subject", "learn_dataset",
           "run_dataset_study", "run_study", "study_statistics", "summarize", "trial_seed", "unit_means"]

"""The console's workflow (the paper's, in one session): record demonstrations, learn from
them in a worker process, and run a user study with counterbalanced modes.

Three pieces, each used by :class:`~teleprim.interfaces.console.runtime.ConsoleSession`
(which owns the real-time loop and calls them between or outside its cycles):

:class:`DemoSampler`, :class:`DemoRecorder`
    The loop samples the slave's position while recording (every :data:`RECORD_EVERY`
    control cycles); the recorder saves each demonstration atomically as ``data_dir/demo_NN.csv`` in the
    format ``teleprim learn`` reads (``t,<DOF names>``, as ``teleprim synth`` writes it),
    with the rig file ``data_dir/rig.json`` beside the demos. ``discard`` deletes the last
    demo this session saved (re-record: discard, then record again).
:class:`LearnJob`
    ``teleprim learn`` on every demo of ``data_dir``, in a spawned worker process (the
    real-time loop keeps its core and its GIL), progress from the EM's iterations; the
    worker writes ``data_dir/model.json`` atomically and the job hands the loaded model to
    the session. A failed learn reports its one-line error; nothing else changes.
:class:`StudyPlan`
    A real user study: one subject, ``trials`` per mode, the modes in a counterbalanced
    order (:func:`balanced_latin_square`, the row chosen by how many subjects ``data_dir``
    already holds), one row per trial in ``teleprim study``'s format; when the last trial
    ends, :func:`write_study` writes ``study.json``, ``study.md`` and the figures of
    Figs. 10-11 (and 13) with :mod:`teleprim.evaluation.study`'s statistics and
    :mod:`teleprim.report`'s writers into ``data_dir/study-<subject>/``; once two subjects
    have run the same modes, :func:`write_pooled_study` pools them all into
    ``data_dir/study-all/`` with the subjects as units.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import queue
import re
import threading
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleprim import io as tio
from teleprim.errors import TeleprimError
from teleprim.interrupts import worker_signals
from teleprim.report.study_text import study_files
from teleprim.sharing.loop import SessionResult
from teleprim.task.rig import Rig

#: Demos are sampled every this many control cycles (100 Hz at 1 kHz, the rate of
#: ``teleprim synth``'s demos; learning re-samples every demo anyway).
RECORD_EVERY = 10
#: Longest demonstration (s): a recording is stopped (and saved) when it reaches it.
MAX_DEMO_SECONDS = 600.0
#: Fewest samples of a demo (``teleprim.data.demos.MIN_SAMPLES``, the derivative filter's).
MIN_DEMO_SAMPLES = 8
#: File names of the demos of a data folder.
DEMO_PATTERN = re.compile(r"^demo_(\d{2,})\.csv$")
#: Most trials per mode and longest subject id of a console study.
MAX_STUDY_TRIALS = 100
MAX_SUBJECT_LENGTH = 64
_SUBJECT = re.compile(r"^[A-Za-z0-9_-]+$")
#: The folder (``data_dir/study-all``) of every subject's rows pooled, subjects as units; its
#: name is no subject's.
POOLED = "all"
#: Largest ``study.json`` the pooled study reads (100 trials x 3 modes is about 100 kB).
MAX_STUDY_FILE_BYTES = 16 * 1024**2


def demo_files(data_dir: Path) -> list[Path]:
    """The demo files of ``data_dir`` (``demo_NN.csv``), in the order of their numbers."""
    if not data_dir.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in data_dir.iterdir() if (m := DEMO_PATTERN.match(p.name)) and p.is_file()]
    return [p for _, p in sorted(found)]


def _next_demo_path(data_dir: Path) -> Path:
    numbers = [int(m.group(1)) for p in demo_files(data_dir) if (m := DEMO_PATTERN.match(p.name))]
    return data_dir / f"demo_{(max(numbers) + 1) if numbers else 0:02d}.csv"


def check_rig_file(data_dir: Path, rig: Rig) -> bool:
    """Whether ``data_dir/rig.json`` must be written: False if it holds ``rig`` already.

    Raises
    ------
    TeleprimError
        If ``data_dir/rig.json`` holds another rig (its demos belong to another task).
    """
    path = data_dir / "rig.json"
    if not path.exists():
        return True
    if Rig.load(path) != rig:
        raise TeleprimError(f"{path}: holds another rig than the session's; record into another --data folder")
    return False


class DemoRecorder:
    """Saves demonstrations of the slave's path into ``data_dir``.

    The real-time loop samples the path (:class:`DemoSampler`); this object checks that a
    recording may start and writes what the loop sampled.

    Parameters
    ----------
    data_dir : Path or None
        Where demos go; None refuses recording.
    rig : Rig
        Written beside the demos as ``rig.json``.
    names : tuple of str
        The DOF names, the demo's columns after ``t``.
    """

    def __init__(self, data_dir: Path | None, rig: Rig, names: tuple[str, ...]) -> None:
        self.data_dir = data_dir
        self.rig = rig
        self.names = tuple(names)
        #: Demos saved by this session, oldest first (``discard`` removes the last).
        self.saved: list[Path] = []

    def _folder(self) -> Path:
        if self.data_dir is None:
            raise TeleprimError("record: the session has no data folder (teleprim console --data DIR)")
        return self.data_dir

    @property
    def count(self) -> int:
        """Demo files in ``data_dir``."""
        return len(demo_files(self.data_dir)) if self.data_dir is not None else 0

    def check_start(self) -> None:
        """Raise :class:`~teleprim.errors.TeleprimError` if a demo cannot be recorded: no data
        folder, or one that holds another rig."""
        check_rig_file(self._folder(), self.rig)

    def save(self, t: np.ndarray, X: np.ndarray) -> Path:
        """Save a sampled demo as the next ``demo_NN.csv`` (and ``rig.json`` if missing),
        atomically.

        Parameters
        ----------
        t : array, shape (n,)
            Seconds since the recording started.
        X : array, shape (n, n_dofs)
            Positions, columns in ``names`` order.

        Returns
        -------
        Path
            The demo file.

        Raises
        ------
        TeleprimError
            If the demo is too short (fewer than :data:`MIN_DEMO_SAMPLES` samples) or holds
            a non-finite position; nothing is written.
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        X = np.asarray(X, dtype=float).reshape(t.size, len(self.names))
        if t.size < MIN_DEMO_SAMPLES:
            raise TeleprimError(f"record: the demo has {t.size} samples, fewer than {MIN_DEMO_SAMPLES} "
                                f"({MIN_DEMO_SAMPLES * RECORD_EVERY} control cycles); nothing saved")
        if not (np.isfinite(X).all() and np.isfinite(t).all()):
            raise TeleprimError("record: the demo holds a non-finite value; nothing saved")
        folder = self._folder()
        path = _next_demo_path(folder)
        files: list[tuple[Path, str | bytes]] = [(path, tio.csv_text(("t", *self.names), [t, *X.T]))]
        if check_rig_file(folder, self.rig):
            files.append((folder / "rig.json", json.dumps(self.rig.to_dict(), indent=2) + "\n"))
        tio.write_all(files)
        self.saved.append(path)
        return path

    def discard(self) -> Path:
        """Delete the last demo this session saved.

        Returns
        -------
        Path
            The file removed.

        Raises
        ------
        TeleprimError
            If this session saved no demo that is still there.
        """
        while self.saved:
            path = self.saved.pop()
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
                return path
        raise TeleprimError("record: this session has saved no demo to discard")


#: File names of the trials of a data folder's ``trials/`` (``trial_NNN.csv`` and ``.mcap``).
TRIAL_PATTERN = re.compile(r"^trial_(\d{3,})\.(csv|mcap)$")


def save_trial(data_dir: Path, result: SessionResult, rig: Rig) -> tuple[Path, Path]:
    """Save a finished trial as ``data_dir/trials/trial_NNN.csv`` (RUN.csv's format:
    :meth:`SessionResult.columns`) and ``trial_NNN.mcap`` (:mod:`teleprim.interfaces.foxglove`'s
    channels), both or neither (:func:`teleprim.io.write_all`).

    NNN is one past the highest number already in ``trials/``: a later session in the same
    folder adds its trials after the earlier ones, never over them.

    Parameters
    ----------
    data_dir : Path
    result : SessionResult
        The trial (``t`` (n,), ``X`` (n, n_dofs), ...).
    rig : Rig

    Returns
    -------
    (Path, Path)
        The CSV and the MCAP file.
    """
    from teleprim.interfaces.foxglove import mcap_writer

    folder = data_dir / "trials"
    taken = [int(m.group(1)) for p in folder.iterdir() if (m := TRIAL_PATTERN.match(p.name))] \
        if folder.is_dir() else []
    stem = folder / f"trial_{(max(taken) + 1) if taken else 1:03d}"
    csv_path, mcap_path = stem.with_suffix(".csv"), stem.with_suffix(".mcap")
    header, columns = result.columns()
    tio.write_all([(csv_path, tio.csv_text(header, columns)), (mcap_path, mcap_writer(result, rig, mcap_path))])
    return csv_path, mcap_path


class DemoSampler:
    """The loop's side of a recording: every :data:`RECORD_EVERY`-th position from
    :meth:`start` on, up to :data:`MAX_DEMO_SECONDS`."""

    def __init__(self) -> None:
        self.recording = False
        self._t: list[float] = []
        self._X: list[list[float]] = []
        self._t0 = 0.0
        self._every = 0

    def start(self, t: float) -> None:
        if self.recording:
            raise TeleprimError("record: a recording is running; stop it first")
        self._t, self._X, self._t0, self._every = [], [], float(t), 0
        self.recording = True

    def sample(self, t: float, position: list[float]) -> bool:
        """Keep ``position`` if it is its turn; False once the demo is
        :data:`MAX_DEMO_SECONDS` long (the caller stops it)."""
        if self._every == 0:
            self._t.append(t - self._t0)
            self._X.append(position)
        self._every = (self._every + 1) % RECORD_EVERY
        return t - self._t0 < MAX_DEMO_SECONDS

    def stop(self) -> tuple[np.ndarray, np.ndarray]:
        """End the recording: the samples' times (n,) and positions (n, n_dofs)."""
        if not self.recording:
            raise TeleprimError("record: no recording is running")
        self.recording = False
        t, X = np.array(self._t, dtype=float), np.array(self._X, dtype=float)
        self._t, self._X = [], []
        return t, X


# --- learning in a worker process ----------------------------------------------------------

#: The EM's iterations (``teleprim.learning.learn.MAX_ITER``) span this part of the progress bar.
_EM_SPAN = (0.1, 0.9)


def _learn_worker(paths: list[str], options: dict[str, Any], out: str, messages: Any) -> None:
    """The learn job's process: ``teleprim learn PATHS -o OUT`` with progress messages.

    Messages put on ``messages``: ``("progress", fraction, text)``, then ``("done", out)``
    or ``("failed", one-line message)``. Top level of an importable module: spawn-safe.
    The commands' numeric guard holds here (numpy errors and RuntimeWarnings raise, other
    warnings of dependencies are not the user's concern); Ctrl-C at the server's terminal
    is the server's to handle, which ends this worker.
    """
    worker_signals()
    warnings.simplefilter("ignore")
    warnings.simplefilter("error", RuntimeWarning)
    try:
        from teleprim.learning.learn import MAX_ITER, learn

        lo, hi = _EM_SPAN

        def progress(iteration: int, objective: float) -> None:
            frac = lo + (hi - lo) * min(iteration / MAX_ITER, 1.0)
            messages.put(("progress", frac, f"EM iteration {iteration}"))

        messages.put(("progress", 0.02, f"loading {len(paths)} demos"))
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            model = learn(paths, progress=progress, **options)
            messages.put(("progress", hi, "writing the model"))
            model.save(out)
        messages.put(("done", out))
    except TeleprimError as exc:
        messages.put(("failed", str(exc)))
    except Exception as exc:  # a one-line error in the page, whatever went wrong
        messages.put(("failed", f"learn: {type(exc).__name__}: {exc}".splitlines()[0]))


@dataclass
class LearnStatus:
    """What the page shows of the learn job (``state()["learn"]``)."""

    status: str = "idle"  # idle | running | done | failed
    progress: float = 0.0
    message: str = ""
    model: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "progress": float(self.progress), "message": self.message,
                "model": self.model}


class LearnJob:
    """Learns a model from the demos of ``data_dir`` in a spawned worker process.

    :meth:`start` returns at once; a monitor thread reads the worker's messages into
    :attr:`status` and, when the model is written, loads it and calls ``on_model(model)``
    (from the monitor thread).

    Parameters
    ----------
    on_model : callable(Primitive)
        Called with the new model when it is written and loaded.
    """

    def __init__(self, on_model: Callable[[Any], None]) -> None:
        self._on_model = on_model
        self._lock = threading.Lock()
        self.status = LearnStatus()
        self._process: Any = None
        self._monitor: threading.Thread | None = None
        self._cancelled = False

    @property
    def running(self) -> bool:
        return self.status.status == "running"

    def start(self, data_dir: Path | None, kind: str | None = None, components: int | None = None) -> dict[str, Any]:
        """Start learning from every demo of ``data_dir``.

        Raises
        ------
        TeleprimError
            No data folder, fewer than 2 demos, or a learn job running.
        """
        if data_dir is None:
            raise TeleprimError("learn: the session has no data folder (teleprim console --data DIR)")
        paths = demo_files(data_dir)
        if len(paths) < 2:
            raise TeleprimError(f"learn: needs at least 2 demos in {data_dir}, it holds {len(paths)}")
        options: dict[str, Any] = {"kind": kind or "rhythmic"}
        if components is not None:
            options["components"] = components
        out = data_dir / "model.json"
        with self._lock:
            if self.running:
                raise TeleprimError("learn: a learn job is running")
            # spawn: a forked child of a process with a running 1 kHz thread and an asyncio
            # loop would inherit their locks in whatever state they were.
            ctx = multiprocessing.get_context("spawn")
            messages = ctx.Queue()
            self._process = ctx.Process(target=_learn_worker, args=([str(p) for p in paths], options, str(out),
                                                                      messages), daemon=True, name="teleprim-learn")
            self._cancelled = False
            self.status = LearnStatus("running", 0.0, f"starting: {len(paths)} demos", None)
            self._process.start()
            self._monitor = threading.Thread(target=self._watch, args=(self._process, messages),
                                             name="teleprim-learn-monitor", daemon=True)
            self._monitor.start()
        return {"demos": len(paths), "output": str(out)}

    def _watch(self, process: Any, messages: Any) -> None:
        # What each message of the worker does; True once the job is over.
        handlers: dict[str, Callable[..., bool]] = {
            "progress": self._on_progress, "done": self._on_done, "failed": self._on_failed}
        while True:
            try:
                kind, *rest = messages.get(timeout=0.1)
            except queue.Empty:
                if process.is_alive():
                    continue
                try:  # one more look: the last message may have arrived with the exit
                    kind, *rest = messages.get(timeout=0.2)
                except queue.Empty:
                    if not self._cancelled:
                        self._finish("failed", f"learn: the worker process died (exit code {process.exitcode})")
                    break
            if handlers[kind](*rest):
                break
        process.join(timeout=5)
        with contextlib.suppress(Exception):
            messages.close()

    def _on_progress(self, fraction: float, text: str) -> bool:
        with self._lock:
            self.status = LearnStatus("running", float(fraction), str(text), None)
        return False

    def _on_done(self, path: str) -> bool:
        self._load(Path(path))
        return True

    def _on_failed(self, message: str) -> bool:
        self._finish("failed", str(message))
        return True

    def _load(self, path: Path) -> None:
        from teleprim.learning.model import load_model

        try:
            model = load_model(path)
            self._on_model(model)
        except TeleprimError as exc:
            self._finish("failed", str(exc))
            return
        k = model.training.recorded("components")
        self._finish("done", f"learned K = {k}, period {model.phase.duration:.2f} s", str(path))

    def _finish(self, status: str, message: str, model: str | None = None) -> None:
        with self._lock:
            self.status = LearnStatus(status, 1.0 if status == "done" else self.status.progress, message, model)

    def cancel(self) -> None:
        """Stop a running job (its worker is terminated, no model is written or loaded)."""
        with self._lock:
            process, monitor = self._process, self._monitor
            self._cancelled = True
        if process is not None and process.is_alive():
            process.terminate()
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
                process.join(timeout=5)
        if monitor is not None:
            monitor.join(timeout=5)
        with self._lock:
            if self.status.status == "running":
                self.status = LearnStatus("idle", 0.0, "cancelled", None)


# --- the user study ------------------------------------------------------------------------

def balanced_latin_square(n: int) -> list[list[int]]:
    """A balanced (Williams) Latin square of ``n`` conditions.

    Every condition appears once in every position and follows every other condition
    equally often (immediate carry-over balanced). For odd ``n`` this needs ``2n`` rows:
    the ``n`` rows of the square and their reverses.

    Parameters
    ----------
    n : int
        Number of conditions, at least 1.

    Returns
    -------
    list of list of int
        ``n`` rows (even ``n``) or ``2n`` rows (odd ``n``), each a permutation of
        ``range(n)``.
    """
    if n < 1:
        raise TeleprimError(f"study: a Latin square needs at least 1 condition, got {n}")
    # First row 0, 1, n-1, 2, n-2, ...; row r adds r (mod n) to it (Williams 1949).
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    return rows if n % 2 == 0 else rows + [row[::-1] for row in rows]


def subject_order(modes: Sequence[str], index: int) -> list[str]:
    """The modes in the order of subject ``index`` (0-based): row ``index`` modulo the
    rows of :func:`balanced_latin_square` over ``modes``."""
    rows = balanced_latin_square(len(modes))
    return [modes[k] for k in rows[index % len(rows)]]


def check_subject(subject: object) -> str:
    """A subject id usable as a folder name: 1-64 letters, digits, ``_`` or ``-``."""
    if not isinstance(subject, str) or not (0 < len(subject) <= MAX_SUBJECT_LENGTH) or not _SUBJECT.match(subject):
        raise TeleprimError(f"study: subject must be 1-{MAX_SUBJECT_LENGTH} letters, digits, '_' or '-', "
                            f"got {subject!r}")
    if subject == POOLED:
        raise TeleprimError(f"study: subject {POOLED!r} names the pooled results (study-{POOLED}); choose another")
    return subject


def subjects_in(data_dir: Path) -> list[str]:
    """The subjects whose study ``data_dir`` holds (``study-<subject>/study.json``), sorted."""
    if not data_dir.is_dir():
        return []
    return sorted(p.name[len("study-"):] for p in data_dir.glob("study-*")
                  if (p / "study.json").is_file() and p.name != f"study-{POOLED}")


@dataclass
class StudyPlan:
    """One subject's study: the schedule, the trials done, and their rows.

    Attributes
    ----------
    subject : str
    trials : int
        Trials per mode.
    order : list of str
        The modes in this subject's counterbalanced order.
    order_index : int
        The subject's row of the balanced Latin square.
    schedule : list of str
        The mode of every trial: ``order``'s modes in blocks of ``trials``.
    rows : list of dict
        One per finished trial, ``teleprim study``'s row format.
    sessions : dict
        ``{mode: SessionResult}`` of each mode's first trial (for the clock figure).
    output : Path or None
        Where the results were written, once done.
    error : str or None
        Why they could not be written.
    pooled : Path or None
        Where every subject's rows were pooled (``study-all``), once two subjects ran the
        same modes.
    """

    subject: str
    trials: int
    order: list[str]
    order_index: int
    schedule: list[str] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)
    sessions: dict[str, SessionResult] = field(default_factory=dict)
    output: Path | None = None
    operator_axes: tuple[str, ...] = ("y",)
    error: str | None = None
    pooled: Path | None = None

    def __post_init__(self) -> None:
        if not self.schedule:
            self.schedule = [m for m in self.order for _ in range(self.trials)]

    @property
    def current(self) -> int:
        """Index of the trial under way (or next), ``len(schedule)`` when done."""
        return len(self.rows)

    @property
    def done(self) -> bool:
        return self.current >= len(self.schedule)

    @property
    def mode(self) -> str | None:
        return None if self.done else self.schedule[self.current]

    def record(self, result: SessionResult, finished: bool) -> None:
        """Add the row of the trial just ended (the current one)."""
        if self.done:
            return
        ev = result.events
        mode = self.schedule[self.current]
        trial = self.schedule[: self.current].count(mode)
        self.rows.append({
            "subject": self.subject, "trial": trial, "mode": mode, "seed": None,
            "execution_time": float(result.execution_time), "collisions": int(ev.collisions),
            "n_inserted": int(ev.n_inserted), "missed_holes": len(ev.missed_holes),
            "success": bool(ev.success), "finished": bool(finished),
        })
        self.sessions.setdefault(mode, result)

    def to_state(self) -> dict[str, Any]:
        """``state()["study"]``."""
        return {"subject": self.subject, "mode": self.mode, "trial": min(self.current + 1, len(self.schedule)),
                "of": len(self.schedule), "remaining": len(self.schedule) - self.current, "done": self.done,
                "order": list(self.order), "output": str(self.output) if self.output is not None else None,
                "pooled": str(self.pooled) if self.pooled is not None else None, "error": self.error}


def start_study(data_dir: Path | None, subject: object, trials: object, modes: object,
                available: Callable[[str], bool]) -> StudyPlan:
    """A new :class:`StudyPlan`, its arguments checked.

    Parameters
    ----------
    data_dir : Path or None
    subject : str
    trials : int
        Trials per mode, 1 to :data:`MAX_STUDY_TRIALS`.
    modes : list of str
        Distinct modes with an operator (``human-only``, ``human-sync``, ``agent-sync``).
    available : callable(mode) -> bool
        Whether the session can run a mode (an agent mode needs a model).

    Raises
    ------
    TeleprimError
        On a bad argument, a subject whose study is in ``data_dir`` already, or a mode the
        session cannot run.
    """
    from teleprim.evaluation.study import check_modes

    if data_dir is None:
        raise TeleprimError("study: the session has no data folder (teleprim console --data DIR)")
    subject = check_subject(subject)
    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= MAX_STUDY_TRIALS:
        raise TeleprimError(f"study: trials must be an integer in [1, {MAX_STUDY_TRIALS}], got {trials!r}")
    checked = check_modes(modes)  # type: ignore[arg-type]
    missing = [m for m in checked if not available(m)]
    if missing:
        raise TeleprimError(f"study: mode {missing[0]} needs a model (learn one, or teleprim console --model)")
    done = subjects_in(data_dir)
    if subject in done:
        raise TeleprimError(f"study: {data_dir / ('study-' + subject)} exists; choose another subject id")
    index = len(done)
    return StudyPlan(subject=subject, trials=int(trials), order=subject_order(checked, index), order_index=index)


def study_result(plan: StudyPlan, rig: Rig):
    """The plan's rows as a :class:`~teleprim.evaluation.study.StudyResult` (subjects as
    units), summarised and tested by :mod:`teleprim.evaluation.study`."""
    from teleprim.evaluation.study import StudyResult, study_statistics, summarize

    modes = list(plan.order)
    summary, per_subject = summarize(plan.rows, modes)
    settings = {"subjects": 1, "trials": plan.trials, "modes": modes, "operator_axes": list(plan.operator_axes),
                "seed": None, "max_time": None, "n_holes": rig.n_holes, "unit": "subject",
                "source": "teleprim console", "subject": plan.subject, "order": list(plan.order),
                "order_index": plan.order_index, "schedule": list(plan.schedule)}
    return StudyResult(rows=list(plan.rows), summary=summary, per_subject=per_subject,
                       sessions=dict(plan.sessions), subjects=[{"subject": plan.subject}], settings=settings,
                       statistics=study_statistics(plan.rows, modes, "subject"))


def _subject_rows(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """The modes and rows of one subject's ``study.json`` (checked: a hand-edited file is
    refused with its path)."""
    from teleprim.evaluation.study import MEASURES
    from teleprim.inputs import read_json

    doc = read_json(path, "study", max_bytes=MAX_STUDY_FILE_BYTES)
    try:
        modes, rows = list(doc["settings"]["modes"]), list(doc["rows"])
        for row in rows:
            ok = (isinstance(row, dict) and row.get("mode") in modes and isinstance(row.get("subject"), str)
                  and all(isinstance(row.get(m), (int, float)) and not isinstance(row.get(m), bool)
                          and math.isfinite(row[m]) for m in MEASURES))
            if not ok:
                raise TypeError
    except (KeyError, TypeError):
        raise TeleprimError(f"{path}: not a console study's results (settings.modes, rows)") from None
    return modes, rows


def write_pooled_study(data_dir: Path, rig: Rig) -> Path | None:
    """Pool every subject's rows of ``data_dir`` into ``data_dir/study-all/`` (``teleprim
    study``'s files, statistics over the subjects as units), when at least two subjects ran
    the same modes; else None."""
    from teleprim.evaluation.study import StudyResult, study_statistics, summarize

    subjects = subjects_in(data_dir)
    found = [_subject_rows(data_dir / f"study-{k}" / "study.json") for k in subjects]
    if len(found) < 2 or len({tuple(sorted(m)) for m, _ in found}) != 1:
        return None
    modes = found[0][0]
    rows = [r for _, rs in found for r in rs]
    summary, per_subject = summarize(rows, modes)
    settings = {"subjects": len(subjects), "modes": modes, "n_holes": rig.n_holes, "unit": "subject",
                "source": "teleprim console", "pooled": subjects,
                "trials": max(sum(1 for r in rs if r["mode"] == modes[0]) for _, rs in found)}
    result = StudyResult(rows=rows, summary=summary, per_subject=per_subject,
                         subjects=[{"subject": k} for k in subjects], settings=settings,
                         statistics=study_statistics(rows, modes, "subject"))
    outdir = data_dir / f"study-{POOLED}"
    tio.write_folder(outdir, study_files(result, outdir))
    return outdir


def write_study(plan: StudyPlan, rig: Rig, data_dir: Path) -> Path:
    """Write the plan's results as ``teleprim study`` does, into ``data_dir/study-<subject>/``:
    ``study.json``, ``study.md``, ``study_time.png``, ``study_errors.png`` and, with a
    shared mode, ``study_clock.png``; all or nothing (:func:`teleprim.io.write_folder`).

    Returns
    -------
    Path
        The folder.
    """
    result = study_result(plan, rig)
    outdir = data_dir / f"study-{plan.subject}"
    tio.write_folder(outdir, study_files(result, outdir))
    return outdir


__all__ = ["DEMO_PATTERN", "MAX_DEMO_SECONDS", "RECORD_EVERY", "TRIAL_PATTERN", "DemoRecorder", "DemoSampler",
           "LearnJob", "LearnStatus", "StudyPlan", "balanced_latin_square", "check_rig_file", "check_subject",
           "demo_files", "save_trial", "start_study", "study_result", "subject_order", "subjects_in",
           "write_pooled_study", "write_study"]

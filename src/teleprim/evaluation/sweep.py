"""Sweeps: a grid of simulate or study runs in one table, resumable, on any backend.

A sweep file (TOML) names what each cell runs (``run = "simulate"`` or ``"study"``), where
its model comes from (``[data]``: the synthetic generator or its hard variant, learned per
data set seed and K, or model files), the operator (``[operator]``), fixed settings of the
runs (``[simulate]``, ``[study]``) and the grid (``[grid]``: every key a value or a list;
the cells are their product). See :data:`GRID_KEYS` and the README's "Sweeps".

Every cell is keyed by a hash of all its settings (and of the bytes of any file it reads),
and written to ``DIR/cells/<key>.json`` atomically by the driver as soon as it finishes: a
killed sweep loses at most the cells in flight, a rerun skips the cells already there, and
a changed grid file only reuses the cells whose settings are unchanged. Models learned from
generated data are cached the same way (``DIR/models/<key>.json``). At the end the table of
the grid's cells, in grid order, is written as ``DIR/results.parquet`` and
``DIR/results.csv``.

Cells run through a backend (:mod:`teleprim.evaluation.backends`): the same function
(:func:`run_task`) and the same seeds on every engine, so the table does not depend on it
(only ``seconds`` and ``cpu_seconds``, each cell's wall and CPU time, do).
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import time
import tomllib
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleprim import io as tio
from teleprim import schema as S
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.interrupts import _state as _interrupt_state
from teleprim.names import LazyNames
from teleprim.numerics.constants import TWO_PI

#: Version of a cell's file and of its key; a change makes earlier cells count as missing
#: (2: cells carry the agent-synchronized clock's name and settings, ``[clock]``).
CELL_FORMAT = 2
#: Most cells of one sweep (a simulate cell takes about a second, a study cell minutes).
MAX_CELLS = 10_000
#: Most values of one grid key.
MAX_VALUES = 1000

RUNS = ("simulate", "study")
SOURCES = ("synth", "hard", "files")
_AUTO = S.String(choices=("auto",))
_SEED = S.SEED

#: The grid's axes, in the order the cells are enumerated: ``key: (spec of one value,
#: default)``. ``"auto"`` is the library's default (K by the EM's rule, sigma_s = N delta /
#: 8, look-back N / 4); ``autonomous_after = "never"`` runs shared to the end.
GRID_KEYS: dict[str, tuple[Any, Any]] = {
    "dataset": (_SEED, 0),
    "components": (S.Either((S.Number(1, 1000, integer=True), _AUTO)), "auto"),
    "mode": (S.String(choices=LazyNames("teleprim.sharing.loop", "MODES")), "agent-sync"),
    "operator_axes": (S.String(max_len=200, nonempty=True), "y"),
    "speed": (S.Number(0.05, 20.0), 1.0),
    "autonomous_after": (S.Either((S.Number(0, 1), S.String(choices=("never",)))), "never"),
    "N": (S.Number(1, 100_000, integer=True), 4000),
    "delta": (S.Number(0, 0.1, lo_open=True), 2e-4),
    "Delta": (S.Number(0, 1, lo_open=True), 1e-3),
    "sigma_s": (S.Either((S.Number(0, 10, lo_open=True), _AUTO)), "auto"),
    "lookback": (S.Either((S.Number(1, 100_000, integer=True), _AUTO)), "auto"),
    "seed": (_SEED, 0),
}
#: Grid keys of the agent-synchronized clock (Table 1): N, delta, Delta, sigma_s, look-back.
CLOCK_KEYS = ("N", "delta", "Delta", "sigma_s", "lookback")
#: Each of those keys as the window clock's own setting (ClockEstimator's keyword).
_WINDOW_SETTING = {"N": "window", "delta": "step", "Delta": "increment", "sigma_s": "sigma_s", "lookback": "lookback"}
#: Grid keys a study cell takes (run_study has no clock, speed or mode settings).
STUDY_GRID_KEYS = ("dataset", "components", "operator_axes", "seed")
_FLOAT_KEYS = {"speed", "autonomous_after", "delta", "Delta", "sigma_s", "rate", "max_time"}

_MAX_TIME = S.Number(0, 5000.0, lo_open=True)
SWEEP_SCHEMA = S.Object({
    "run": S.Field(S.String(choices=RUNS), required=False),
    "data": S.Field(S.Object({
        "source": S.Field(S.String(choices=SOURCES), required=False),
        "demos": S.Field(S.Number(2, 100, integer=True), required=False),
        "samples": S.Field(S.Number(20, 5000, integer=True), required=False),
        "rate": S.Field(S.Number(10, 10_000), required=False),
        "models": S.Field(S.Array(S.String(max_len=4096, nonempty=True), min_len=1, max_len=MAX_VALUES,
                                  what="model file paths"), required=False),
        "rig": S.Field(S.String(max_len=4096, nonempty=True), required=False),
    }), required=False),
    "operator": S.Field(S.Object({
        "kind": S.Field(S.String(choices=LazyNames("teleprim.sim.registry", "OPERATORS")), required=False),
        "recording": S.Field(S.String(max_len=4096, nonempty=True), required=False),
        "pace": S.Field(S.String(choices=("learned", "recorded")), required=False),
    }), required=False),
    "simulate": S.Field(S.Object({"max_time": S.Field(_MAX_TIME, required=False)}), required=False),
    # clock.settings is the clock's own (teleprim.sharing.clocks.check_clock_settings), checked apart.
    "clock": S.Field(S.Object({
        "name": S.Field(S.String(choices=LazyNames("teleprim.sharing.clocks", "CLOCKS")), required=False),
    }), required=False),
    "study": S.Field(S.Object({
        "subjects": S.Field(S.Number(1, 1000, integer=True), required=False),
        "trials": S.Field(S.Number(1, 100, integer=True), required=False),
        "modes": S.Field(S.Array(S.String(choices=LazyNames("teleprim.evaluation.study", "STUDY_MODES")), min_len=1,
                                 max_len=3, what="study modes"), required=False),
        "max_time": S.Field(_MAX_TIME, required=False),
    }), required=False),
    "grid": S.Field(S.Object({k: S.Field(S.Array(spec, min_len=1, max_len=MAX_VALUES, what="values"),
                                         required=False) for k, (spec, _) in GRID_KEYS.items()}),
                    required=False),
})

#: The measures of a simulate cell (``teleprim simulate``'s M.json, flattened).
SIMULATE_MEASURES = ("execution_time", "n_inserted", "holes_inserted", "missed_holes", "collisions",
                     "max_contact_force", "success", "clock_slope", "clock_relative_slope",
                     "slope_to_operator", "autonomous_fraction")
#: Per study mode (``agent_sync_execution_time``, ...): means over the study's trials.
STUDY_MEASURES = ("execution_time", "collisions", "missed_holes", "success_rate")


# --- the sweep file -----------------------------------------------------------------------
@dataclass
class Sweep:
    """A parsed, checked sweep file.

    Attributes
    ----------
    path : Path
        The file (relative paths inside it are relative to its folder).
    run : {"simulate", "study"}
    data, operator, simulate, study : dict
        The sections, defaults filled in.
    clock : dict
        ``name`` (a :data:`~teleprim.sharing.clocks.CLOCKS` name; by default ``"window"`` for
        simulate cells, whose grid has Table 1's keys, and the agent's default for study cells)
        and ``settings`` (over the named one's, checked by name).
    grid : dict of str to list
        Every key of :data:`GRID_KEYS` that applies to ``run``, its values canonical.
    inputs : list of Path
        Files the cells read (models, recording, rig).
    """

    path: Path
    run: str
    data: dict[str, Any]
    operator: dict[str, Any]
    simulate: dict[str, Any]
    study: dict[str, Any]
    grid: dict[str, list[Any]]
    clock: dict[str, Any] = field(default_factory=lambda: {"name": "window", "settings": {}})
    inputs: list[Path] = field(default_factory=list)
    #: SHA-256 of each file the cells read, by its path as written in the sweep file.
    _digests: dict[str, str] = field(default_factory=dict)

    def cells(self) -> list[dict[str, Any]]:
        """Every distinct cell's settings, in grid order.

        Settings that do not apply to a cell are ``None`` (the clock's outside
        agent-sync, the operator's in autonomous runs), so such cells are run once.
        """
        keys = list(self.grid)
        seen: set[str] = set()
        out = []
        for values in itertools.product(*(self.grid[k] for k in keys)):
            cell = self._cell(dict(zip(keys, values)))
            key = cell_key(cell)
            if key not in seen:
                seen.add(key)
                out.append(cell)
        return out

    def _digest(self, path: str | None) -> str | None:
        """The SHA-256 of an input file the sweep names (``None`` for none)."""
        return None if path is None else self._digests.get(path)

    def _clock_cell(self, follows: bool) -> dict[str, Any]:
        """The clock's columns: its name and its settings as canonical JSON (None where no
        agent follows the operator, or no setting is given)."""
        settings = self.clock["settings"]
        return {"clock": self.clock["name"] if follows else None,
                "clock_settings": json.dumps(settings, sort_keys=True) if follows and settings else None}

    def _cell(self, g: dict[str, Any]) -> dict[str, Any]:
        d, op = self.data, self.operator
        files = d["source"] == "files"
        cell: dict[str, Any] = {
            "run": self.run, "source": d["source"],
            "demos": None if files else d["demos"], "samples": None if files else d["samples"],
            "rate": None if files else d["rate"],
            "dataset": None if files else g["dataset"],
            "model": g["dataset"] if files else None,
            "model_sha256": self._digests.get(g["dataset"]) if files else None,
            "components": None if files else g["components"],
        }
        if self.run == "study":
            st = self.study
            cell.update({"subjects": st["subjects"], "trials": st["trials"], "modes": ",".join(st["modes"]),
                         "operator_axes": g["operator_axes"], "rig_sha256": self._digest(d.get("rig")),
                         "seed": g["seed"], "max_time": st["max_time"], **self._clock_cell(True)})
            return cell
        mode = g["mode"]
        from teleprim.sharing.loop import MODES

        shared = MODES[mode].needs_operator_axes
        has_operator = MODES[mode].needs_operator
        replay = has_operator and op["kind"] == "replay"
        cell.update({
            "mode": mode,
            "operator": op["kind"] if has_operator else None,
            "recording": op.get("recording") if replay and files else None,
            "recording_sha256": self._digest(op.get("recording")) if replay and files else None,
            "pace": op["pace"] if replay and not files else None,
            "operator_axes": g["operator_axes"] if shared else None,
            "speed": g["speed"] if replay else None,
            # A switch to autonomy needs an agent that is not autonomous already.
            "autonomous_after": (None if g["autonomous_after"] == "never" or not shared
                                 else g["autonomous_after"]),
        })
        follows = MODES[mode].follows_operator
        cell.update(self._clock_cell(follows))
        for k in CLOCK_KEYS:
            v = g[k] if follows and self.clock["name"] == "window" else None
            cell[k] = None if v == "auto" else v
        cell["rig_sha256"] = self._digest(d.get("rig"))
        cell.update({"seed": g["seed"], "max_time": self.simulate["max_time"]})
        return cell


def _canonical(key: str, v: Any) -> Any:
    if isinstance(v, str):
        return v
    return float(v) if key in _FLOAT_KEYS else int(v)


def _axes_text(file: Path, text: str, names: Sequence[str], where: str) -> str:
    axes = [a.strip() for a in text.split(",")]
    if not all(axes):
        raise TeleprimError(f"{file}: {where} must be comma-separated DOF names, got {text!r}")
    if len(set(axes)) != len(axes):
        raise TeleprimError(f"{file}: {where} repeats an axis: {text!r}")
    unknown = [a for a in axes if a not in names]
    if unknown:
        raise TeleprimError(f"{file}: {where}: {', '.join(unknown)} not among the model's DOFs "
                            f"({', '.join(names)})")
    return ",".join(axes)


def _sha256(path: Path, kind: str) -> str:
    from teleprim.inputs import read_bytes

    return hashlib.sha256(read_bytes(path, kind)).hexdigest()


def parse_sweep(path: str | Path, text: str | None = None) -> Sweep:
    """Read and check a sweep file; every problem is one line naming the file and the key.

    Parameters
    ----------
    path : path-like
        The sweep file (TOML).
    text : str, optional
        Its contents, if already read.

    Raises
    ------
    TeleprimError
        If the file cannot be read, is not TOML, has an unknown key or a bad value, or its
        grid has more than :data:`MAX_CELLS` cells.
    """
    from teleprim.inputs import read_text

    path = Path(path)
    if text is None:
        text = read_text(path, "sweep")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TeleprimError(f"{path}: not a valid TOML file ({exc})") from None
    clock_raw = raw.get("clock")
    clock_settings: Any = None
    if isinstance(clock_raw, dict) and "settings" in clock_raw:
        clock_settings = clock_raw["settings"]
        raw = {**raw, "clock": {k: x for k, x in clock_raw.items() if k != "settings"}}
    grid_raw = raw.get("grid")
    if isinstance(grid_raw, dict):
        # A single value is a grid key with one value.
        raw = {**raw, "grid": {k: v if isinstance(v, list) else [v] for k, v in grid_raw.items()}}
    try:
        v = S.check(raw, SWEEP_SCHEMA)
    except S.Invalid as exc:
        raise TeleprimError(f"{path}: {exc}") from None
    run = v.get("run", "simulate")
    data = dict(v.get("data", {}))
    data.setdefault("source", "synth")
    files = data["source"] == "files"
    grid_given = v.get("grid", {})

    def refuse(key: str, why: str) -> None:
        raise TeleprimError(f"{path}: {key} {why}")

    if files:
        if "models" not in data:
            refuse("data.models", "is needed with data.source = \"files\"")
        for k in ("demos", "samples", "rate"):
            if k in data:
                refuse(f"data.{k}", "applies to generated data (data.source \"synth\" or \"hard\"), not to model files")
        for k in ("dataset", "components"):
            if k in grid_given:
                refuse(f"grid.{k}", "applies to generated data; with model files the data sets are data.models")
    else:
        for k in ("models", "rig"):
            if k in data:
                refuse(f"data.{k}", "applies to data.source = \"files\"")
        data.setdefault("demos", 4)
        data.setdefault("samples", 1000)
        data.setdefault("rate", 100.0)
    operator = dict(v.get("operator", {}))
    simulate = {"max_time": None, **v.get("simulate", {})}
    study = {"subjects": 4, "trials": 2, "modes": ["human-only", "human-sync", "agent-sync"], "max_time": None,
             **v.get("study", {})}
    from teleprim.sharing.clocks import DEFAULT_CLOCK, check_clock_settings

    clock_name = v.get("clock", {}).get("name", DEFAULT_CLOCK if run == "study" else "window")
    try:
        clock = {"name": clock_name, "settings": check_clock_settings(clock_settings)}
    except ArgumentError as exc:
        refuse("clock.settings", f"is refused: {exc}")
    twice = [k for k in _WINDOW_SETTING.values() if k in clock["settings"]]
    if run == "simulate" and clock_name == "window" and twice:
        refuse("clock.settings", f"sets {', '.join(twice)}: with the window clock those are the grid's N, delta, "
               "Delta, sigma_s and lookback")
    if run == "simulate" and clock_name != "window":
        given = [k for k in CLOCK_KEYS if k in grid_given]
        if given:
            refuse(f"grid.{given[0]}", "is Table 1's window's; it applies with clock.name = \"window\" only")
    if run == "study":
        for section in ("operator", "simulate"):
            if section in v:
                refuse(f"[{section}]", "applies to run = \"simulate\" (a study's operators are its simulated subjects)")
        extra = [k for k in grid_given if k not in STUDY_GRID_KEYS]
        if extra:
            refuse(f"grid.{extra[0]}",
                   f"applies to run = \"simulate\"; a study cell takes {', '.join(STUDY_GRID_KEYS)}")
        if len(set(study["modes"])) != len(study["modes"]):
            refuse("study.modes", "repeats a mode")
    else:
        if "study" in v:
            refuse("[study]", "applies to run = \"study\"")
        operator.setdefault("kind", "replay")
        if operator["kind"] == "reactive":
            for k in ("recording", "pace"):
                if k in operator:
                    refuse(f"operator.{k}", "applies to operator.kind = \"replay\"")
            if "speed" in grid_given:
                refuse("grid.speed", "applies to operator.kind = \"replay\" (a reactive operator has its own pace)")
        elif files:
            if "recording" not in operator:
                refuse("operator.recording", "is needed to replay an operator with model files")
            if "pace" in operator:
                refuse("operator.pace", "applies to generated data (a recording is replayed at its own pace)")
        else:
            if "recording" in operator:
                refuse("operator.recording",
                       "applies to data.source = \"files\" (generated data replay a held-out demo)")
            operator.setdefault("pace", "learned")
    grid: dict[str, list[Any]] = {}
    applicable = STUDY_GRID_KEYS if run == "study" else tuple(GRID_KEYS)
    for k in applicable:
        if files and k in ("dataset", "components"):
            continue
        values = [_canonical(k, x) for x in grid_given.get(k, [GRID_KEYS[k][1]])]
        if len(set(map(repr, values))) != len(values):
            refuse(f"grid.{k}", "repeats a value")
        grid[k] = values
    base = path.parent
    inputs: list[Path] = []
    sweep = Sweep(path=path, run=run, data=data, operator=operator, simulate=simulate, study=study, grid=grid,
                  clock=clock)
    names: list[tuple[str, ...]] = []
    circular = True  # the synthetic data sets are rhythmic
    if files:
        from teleprim.learning.model import load_model
        from teleprim.task.rig import Rig, check_units, rig_label

        if len(set(data["models"])) != len(data["models"]):
            refuse("data.models", "repeats a file")
        grid["dataset"] = list(data["models"])
        rig_path = base / data["rig"] if data.get("rig") is not None else None
        if rig_path is not None:
            rig = Rig.load(rig_path)
            sweep._digests[data["rig"]] = _sha256(rig_path, "rig")
            inputs.append(rig_path)
        else:
            from teleprim.data.synth import synth_rig

            rig = synth_rig()
        circular = False
        for m in data["models"]:
            p = base / m
            model = load_model(p)
            if model.n_dofs != 3 or sorted(model.names) != sorted((*rig.plane_axes, rig.insert_axis)):
                raise TeleprimError(f"{p}: the simulated slave needs the rig's 3 axes as the model's DOFs, "
                                    f"got {', '.join(model.names)}")
            check_units(model.units, rig, str(p), rig_label(rig_path))
            names.append(tuple(model.names))
            circular |= model.phase.circular
            sweep._digests[m] = _sha256(p, "model")
            inputs.append(p)
        rec = operator.get("recording")
        if rec is not None and run == "simulate":
            from teleprim.sim.operators import load_operator

            p = base / rec
            recording = load_operator(p)
            for n in names:
                if tuple(recording.names) != n:
                    raise TeleprimError(f"{p}: columns {', '.join(recording.names)} differ from the model's DOFs "
                                        f"{', '.join(n)}")
            sweep._digests[rec] = _sha256(p, "demo")
            inputs.append(p)
    else:
        names.append(("x", "y", "z"))
    # Reorder so that the data set axis comes first, as in GRID_KEYS.
    sweep.grid = {k: grid[k] for k in GRID_KEYS if k in grid}
    for text_axes in sweep.grid["operator_axes"]:
        for n in names:
            _axes_text(path, text_axes, n, "grid.operator_axes")
    sweep.grid["operator_axes"] = [_axes_text(path, a, names[0], "grid.operator_axes")
                                   for a in sweep.grid["operator_axes"]]
    if run == "simulate" and circular and clock_name == "window":
        for N in sweep.grid["N"]:
            for d in sweep.grid["delta"]:
                for lb in sweep.grid["lookback"]:
                    lb = N // 4 if lb == "auto" else lb
                    if (N + lb) * d >= math.pi:  # the rhythmic clock's window must span < half a cycle
                        refuse("grid", f"N = {N}, delta = {d:g}, lookback = {lb}: the window (N + lookback) * delta "
                               "must span less than half a cycle (pi)")
    sweep.inputs = inputs
    n_cells = math.prod(len(x) for x in sweep.grid.values())
    if n_cells > MAX_CELLS:
        refuse("grid", f"has {n_cells} cells, more than the {MAX_CELLS} allowed")
    return sweep


def cell_key(cell: Mapping[str, Any]) -> str:
    """A cell's key: the first 16 hex digits of the SHA-256 of its settings (canonical JSON)."""
    text = json.dumps({"format": CELL_FORMAT, **cell}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def model_settings(cell: Mapping[str, Any]) -> dict[str, Any] | None:
    """The settings a cell's learned model depends on (``None`` for model files)."""
    if cell["source"] == "files":
        return None
    return {"source": cell["source"], "demos": cell["demos"], "samples": cell["samples"], "rate": cell["rate"],
            "dataset": cell["dataset"], "components": cell["components"]}


# --- one task (in a worker, anywhere) -------------------------------------------------------
@contextlib.contextmanager
def _numeric_guard() -> Iterator[None]:
    # The command line's guard, in whatever process runs the task: a RuntimeWarning or a
    # floating-point error means the result cannot be trusted.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        warnings.filterwarnings("error", category=RuntimeWarning)
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            yield


def _dataset(settings: Mapping[str, Any]):
    from teleprim.data.synth import synthesize
    from teleprim.data.synth_hard import synthesize_hard

    make = synthesize if settings["source"] == "synth" else synthesize_hard
    # One demo more than learned from: the held-out operator's recording.
    return make(settings["demos"] + 1, seed=settings["dataset"], rate=settings["rate"])


def learn_task(settings: Mapping[str, Any]) -> str:
    """Learn the model of generated data set ``settings`` (see :func:`model_settings`); its JSON."""
    from teleprim.learning.learn import learn

    ds = _dataset(settings)
    k = settings["components"]
    model = learn(ds.demos[: settings["demos"]], kind="rhythmic", components=None if k == "auto" else k,
                  n_samples=settings["samples"])
    return model.to_json()


def _simulate(cell: Mapping[str, Any], model, rig, recording) -> dict[str, Any]:
    from teleprim.data.demos import Demo
    from teleprim.sharing.loop import MODES, cyclic
    from teleprim.sim.registry import make_operator
    from teleprim.sim.session import run_session

    mode = cell["mode"]
    operator = None
    if cell["operator"] == "replay" and cell["pace"] == "learned":
        # The recording stretched to the learned cycle: speed 1 is the learned pace.
        t = recording.t - recording.t[0]
        recording = Demo(t=t * model.phase.duration / t[-1], X=recording.X, names=recording.names,
                         source=recording.source)
    if cell["operator"] is not None:
        operator = make_operator(cell["operator"], model=model, rig=rig, seed=cell["seed"], recording=recording,
                                 speed=cell["speed"])
    # N, delta, Delta, sigma_s and the look-back are Table 1's window's: with that clock (the
    # default of a simulate sweep) a cell sets them; the agent-synchronized default, the
    # (progress, pace) filter with the lead, has none of them.
    settings = json.loads(cell["clock_settings"]) if cell["clock_settings"] else {}
    if cell["clock"] == "window":
        # sigma_s and lookback None: the clock's own rule ("auto" in the grid).
        settings = {**{_WINDOW_SETTING[k]: cell[k] for k in CLOCK_KEYS if cell[k] is not None}, **settings}
    options = MODES[mode].agent_options(clock=cell["clock"], clock_settings=settings)
    axes = tuple(cell["operator_axes"].split(",")) if cell["operator_axes"] else ()
    res = run_session(model, mode, rig, operator, axes, autonomous_after=cell["autonomous_after"],
                      max_time=cell["max_time"], seed=cell["seed"], agent_options=options)
    m = res.metrics()
    clock = m["clock"]
    slope_to_operator = None
    if cell["operator"] == "replay" and clock["slope"] is not None and cyclic(model):
        duration = (recording.t[-1] - recording.t[0]) / cell["speed"]
        slope_to_operator = clock["slope"] / (TWO_PI / duration)  # one cycle over the replay
    return {
        "execution_time": m["execution_time"], "n_inserted": m["n_inserted"],
        "holes_inserted": ",".join(str(h) for h in m["holes_inserted"]), "missed_holes": len(m["missed_holes"]),
        "collisions": m["collisions"], "max_contact_force": m["max_contact_force"], "success": m["success"],
        "clock_slope": clock["slope"], "clock_relative_slope": clock["relative_slope"],
        "slope_to_operator": slope_to_operator, "autonomous_fraction": clock.get("autonomous_fraction"),
    }


def _study(cell: Mapping[str, Any], model, rig) -> dict[str, Any]:
    from teleprim.evaluation.study import run_study

    modes = cell["modes"].split(",")
    res = run_study(model, rig, cell["subjects"], cell["trials"], modes=modes,
                    operator_axes=tuple(cell["operator_axes"].split(",")), seed=cell["seed"], workers=1,
                    max_time=cell["max_time"], clock=cell["clock"],
                    clock_settings=json.loads(cell["clock_settings"]) if cell["clock_settings"] else None)
    out: dict[str, Any] = {}
    for mode in modes:
        sm = res.summary[mode]
        p = mode.replace("-", "_")
        out.update({f"{p}_execution_time": sm["execution_time"]["mean"], f"{p}_collisions": sm["collisions"]["mean"],
                    f"{p}_missed_holes": sm["missed_holes"]["mean"], f"{p}_success_rate": sm["success_rate"]})
    return out


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one task of a sweep; what a backend calls, anywhere.

    ``task["kind"]`` is ``"learn"`` (``settings``: :func:`model_settings`; returns
    ``{"model": JSON text}``) or ``"cell"`` (``cell``: its settings, ``model``: the model's
    JSON text, ``rig``: a rig dict or None, ``recording``: ``(t, X, names)`` or None;
    returns ``{"measures": dict, "error": str or None, "seconds": float, "cpu_seconds":
    float}``: wall and CPU time of this process). A cell whose
    settings the library refuses (a ``TeleprimError``, ``ValueError`` or arithmetic error)
    is finished with its ``error``, not the sweep's end.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    with _numeric_guard():
        if task["kind"] == "learn":
            return {"model": learn_task(task["settings"]), "seconds": time.perf_counter() - t0}
        from teleprim.data.demos import Demo
        from teleprim.data.synth import synth_rig
        from teleprim.learning.model import Primitive
        from teleprim.task.rig import Rig

        cell = task["cell"]
        measures: dict[str, Any] = {}
        error = None
        try:
            model = Primitive.from_dict(json.loads(task["model"]), source=str(cell.get("model") or "model"))
            rig = Rig.from_dict(task["rig"]) if task.get("rig") is not None else synth_rig()
            recording = None
            if task.get("recording") is not None:
                t, X, names = task["recording"]
                recording = Demo(t=np.asarray(t, float), X=np.asarray(X, float), names=tuple(names), source="operator")
            elif cell.get("operator") == "replay" and (learned_from := model_settings(cell)) is not None:
                recording = _dataset(learned_from).demos[cell["demos"]]
            measures = _study(cell, model, rig) if cell["run"] == "study" else _simulate(cell, model, rig, recording)
        except (TeleprimError, ValueError, ArithmeticError) as exc:
            error = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        return {"measures": measures, "error": error, "seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - c0}


# --- the driver ---------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What a sweep did.

    Attributes
    ----------
    rows : list of dict
        One per cell of the grid, in grid order: ``cell`` (its key), its settings, its
        measures, ``error``, ``seconds`` and ``cpu_seconds``.
    reused, computed : int
        Cells found finished in ``DIR/cells``, and cells run now.
    models_learned : int
    stale : int
        Cell files in ``DIR/cells`` that belong to no cell of this grid (an earlier grid).
    wall_time : float
    """

    rows: list[dict[str, Any]]
    reused: int
    computed: int
    models_learned: int
    stale: int
    wall_time: float


@contextlib.contextmanager
def _inside_command() -> Iterator[None]:
    # Cell files are kept when the command is stopped, but they are not its final output:
    # a signal must still stop the sweep after the first cell is written.
    _interrupt_state["nest"] += 1
    try:
        yield
    finally:
        _interrupt_state["nest"] -= 1


def _read_finished(path: Path, expect: Mapping[str, Any], field_name: str) -> dict[str, Any] | None:
    """A finished cell's or model's file, if it is there and holds these settings."""
    from teleprim.inputs import read_text

    try:
        d = json.loads(read_text(path, "model"))
    except (TeleprimError, ValueError):
        return None  # unreadable: run it again
    if not isinstance(d, dict) or d.get("format") != CELL_FORMAT or d.get(field_name) != dict(expect):
        return None
    return d


def _json(d: Any) -> str:
    return json.dumps(tio.json_ready(d), indent=1, allow_nan=False) + "\n"


def run_sweep(sweep: Sweep, outdir: str | Path, backend: str = "processes", workers: int | None = None,
              address: str | None = None, progress: Callable[[int, int], None] | None = None) -> SweepResult:
    """Run a sweep's missing cells into ``outdir``; write the table of all of them.

    Parameters
    ----------
    sweep : Sweep
        From :func:`parse_sweep`.
    outdir : path-like
        Created if needed; ``cells/`` and ``models/`` inside hold what is finished.
    backend : str
        A key of :data:`~teleprim.evaluation.backends.BACKENDS`: ``"processes"`` or ``"ray"``.
    workers : int, optional
        Local processes, or the CPUs of a local Ray instance (default: one per CPU).
    address : str, optional
        Ray: the cluster to connect to (default: start a local instance).
    progress : callable(done, total), optional
        Called after each finished cell.

    Returns
    -------
    SweepResult
    """
    from teleprim.evaluation.backends import get_backend
    from teleprim.inputs import read_text

    t0 = time.perf_counter()
    if workers is not None:
        workers = int(S.argument("workers", workers, S.Number(1, 256, integer=True)))
    outdir = tio.check_folder(outdir)
    cells_dir, models_dir = outdir / "cells", outdir / "models"
    cells = sweep.cells()
    keys = [cell_key(c) for c in cells]
    finished: dict[str, dict[str, Any]] = {}
    for key, cell in zip(keys, cells):
        d = _read_finished(cells_dir / f"{key}.json", cell, "settings")
        if d is not None:
            finished[key] = d
    todo = [i for i, k in enumerate(keys) if k not in finished]
    reused = len(cells) - len(todo)

    # The model and the files every missing cell needs.
    models: dict[str, str] = {}
    learn: dict[str, dict[str, Any]] = {}
    for i in todo:
        ms = model_settings(cells[i])
        if ms is None:
            continue
        mkey = cell_key(ms)
        if mkey in models or mkey in learn:
            continue
        d = _read_finished(models_dir / f"{mkey}.json", ms, "settings")
        if d is not None:
            models[mkey] = d["model"]
        else:
            learn[mkey] = ms
    files: dict[str, Any] = {}
    base = sweep.path.parent
    if sweep.data["source"] == "files":
        from teleprim.sim.operators import load_operator
        from teleprim.task.rig import Rig

        for m in sweep.data["models"]:
            files[m] = read_text(base / m, "model")
        rec = sweep.operator.get("recording")
        if rec is not None and sweep.run == "simulate":
            r = load_operator(base / rec)
            files["recording"] = (r.t.tolist(), r.X.tolist(), list(r.names))
        if sweep.data.get("rig") is not None:
            files["rig"] = Rig.load(base / sweep.data["rig"]).to_dict()

    learned = 0
    computed = 0
    with _inside_command(), get_backend(backend, workers, address) as engine:
        tasks = [{"kind": "learn", "settings": ms} for ms in learn.values()]
        for j, res in engine.run(run_task, tasks):
            mkey = list(learn)[j]
            models[mkey] = res["model"]
            tio.write_all([(models_dir / f"{mkey}.json",
                            _json({"format": CELL_FORMAT, "settings": learn[mkey], "model": res["model"],
                                   "seconds": res["seconds"]}))])
            learned += 1
        tasks = []
        for i in todo:
            cell = cells[i]
            ms = model_settings(cell)
            task: dict[str, Any] = {
                "kind": "cell", "cell": cell,
                "model": models[cell_key(ms)] if ms is not None else files[cell["model"]],
                "rig": files.get("rig"),
                "recording": files.get("recording") if cell.get("operator") == "replay" else None}
            tasks.append(task)
        if progress is not None:
            progress(reused, len(cells))
        for j, res in engine.run(run_task, tasks):
            i = todo[j]
            record = {"format": CELL_FORMAT, "key": keys[i], "settings": cells[i], **res}
            tio.write_all([(cells_dir / f"{keys[i]}.json", _json(record))])
            finished[keys[i]] = json.loads(_json(record))
            computed += 1
            if progress is not None:
                progress(reused + computed, len(cells))
    rows = [table_row(finished[k]) for k in keys]
    stale = 0
    if cells_dir.is_dir():
        stale = sum(1 for p in cells_dir.glob("*.json") if p.stem not in set(keys))
    write_table(rows, outdir, sweep.run)
    return SweepResult(rows=rows, reused=reused, computed=computed, models_learned=learned, stale=stale,
                       wall_time=time.perf_counter() - t0)


# --- the table ----------------------------------------------------------------------------
#: Settings columns and their Arrow types, in table order.
SETTING_COLUMNS = {
    "run": "string", "source": "string", "demos": "int64", "samples": "int64", "rate": "float64",
    "dataset": "int64", "model": "string", "model_sha256": "string", "components": "string",
    "mode": "string", "modes": "string", "subjects": "int64", "trials": "int64", "operator": "string",
    "recording": "string", "recording_sha256": "string", "pace": "string", "operator_axes": "string",
    "speed": "float64", "autonomous_after": "float64", "clock": "string", "clock_settings": "string",
    "N": "int64", "delta": "float64", "Delta": "float64", "sigma_s": "float64", "lookback": "int64",
    "rig_sha256": "string", "seed": "int64", "max_time": "float64",
}
_MEASURE_TYPES = {"n_inserted": "int64", "holes_inserted": "string", "missed_holes": "int64",
                  "collisions": "int64", "success": "bool_"}


def table_row(record: Mapping[str, Any]) -> dict[str, Any]:
    """One row of the table from a finished cell's record."""
    s = record["settings"]
    row: dict[str, Any] = {"cell": record["key"]}
    for k in SETTING_COLUMNS:
        v = s.get(k)
        row[k] = str(v) if k == "components" and v is not None else v
    row.update(record["measures"])
    row["error"] = record["error"]
    row["seconds"] = record["seconds"]
    row["cpu_seconds"] = record.get("cpu_seconds")
    return row


def measure_columns(run: str, modes: Sequence[str] = ()) -> list[str]:
    if run == "simulate":
        return list(SIMULATE_MEASURES)
    return [f"{m.replace('-', '_')}_{x}" for m in modes for x in STUDY_MEASURES]


def table(rows: Sequence[Mapping[str, Any]], run: str):
    """The rows as a :class:`pyarrow.Table` with fixed column types (settings not used by
    ``run`` are dropped)."""
    import pyarrow as pa

    modes = rows[0]["modes"].split(",") if run == "study" and rows else []
    measures = measure_columns(run, modes)
    unused = ({"mode", "operator", "recording", "recording_sha256", "pace", "speed", "autonomous_after",
               *CLOCK_KEYS} if run == "study" else {"modes", "subjects", "trials"})
    columns = ["cell", *(k for k in SETTING_COLUMNS if k not in unused), *measures, "error", "seconds", "cpu_seconds"]
    types = {"cell": "string", **SETTING_COLUMNS, **_MEASURE_TYPES, "error": "string"}
    schema = pa.schema([(c, getattr(pa, types.get(c, "float64"))()) for c in columns])
    return pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in rows], schema=schema)


def write_table(rows: Sequence[Mapping[str, Any]], outdir: Path, run: str) -> list[Path]:
    """``results.parquet`` and ``results.csv`` in ``outdir``, both or neither."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    t = table(rows, run)
    buf = pa.BufferOutputStream()
    pq.write_table(t, buf)
    cbuf = pa.BufferOutputStream()
    pacsv.write_csv(t, cbuf)
    return tio.write_all([(outdir / "results.parquet", buf.getvalue().to_pybytes()),
                          (outdir / "results.csv", cbuf.getvalue().to_pybytes())])


__all__ = ["CLOCK_KEYS", "GRID_KEYS", "MAX_CELLS", "Sweep", "SweepResult", "cell_key", "parse_sweep",
           "run_sweep", "run_task", "table"]

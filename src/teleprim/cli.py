"""The ``teleprim`` command: a thin face over the library.

Parsing, progress display, messages and exit codes live here; algorithms do not. Errors
meant for users (:class:`~teleprim.errors.TeleprimError` and bad options) print one line on
stderr and exit with status 2; no output file is written then.

Every command runs under one guard (:func:`main`): SIGINT/SIGTERM handlers installed before
anything heavy is imported (exit 130/143, one line, no output replaced), numpy's floating
point errors raised (``over``, ``invalid``, ``divide``) and a ``RuntimeWarning`` turned into an
error, other warnings of dependencies silenced; numeric, memory, recursion and OS errors
that reach :func:`main` become the one-line error. Before any work, each command hands its
input and output paths to :func:`teleprim.io.check_outputs`.
"""

from __future__ import annotations

import os
import signal
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Self

import click

from teleprim.errors import TeleprimError
from teleprim.interrupts import Interrupted, outputs_committed, reset_committed
from teleprim.names import LazyNames

if TYPE_CHECKING:  # rich is imported when a bar is shown
    from rich.progress import Progress, TaskID


class LibraryChoice(click.Choice):
    """A choice among the names a library constant or registry holds, read when first needed.

    The library owns its lists of kinds, methods and modes; importing them when the command
    line is built would load numpy, numba and MuJoCo for ``teleprim --help``.

    Parameters
    ----------
    module, attribute : str
        Where the names are: a tuple of strings or a mapping keyed by them
        (``teleprim.dmp.phase``, ``KINDS``).
    """

    def __init__(self, module: str, attribute: str) -> None:
        self._lazy = LazyNames(module, attribute)
        self._names: tuple[str, ...] | None = None
        self.case_sensitive = True

    @property
    def choices(self) -> tuple[str, ...]:
        return self._lazy.names() if self._names is None else self._names

    @choices.setter
    def choices(self, names) -> None:
        self._names = tuple(names)


KIND = LibraryChoice("teleprim.dmp.phase", "KINDS")
#: The agent-synchronized clock (``teleprim.sharing.clocks``), an option of every command that runs it.
CLOCK_OPTION = click.option(
    "--clock", type=LibraryChoice("teleprim.sharing.clocks", "CLOCKS"), default="filter", show_default=True,
    help="agent-sync's clock: filter (the (progress, pace) filter leading over still stretches) or "
         "window (Table 1's windowed search, as in the paper).")
#: The clock's own settings over the named one (``teleprim.sharing.clocks.parse_clock_settings``).
CLOCK_SETTING_OPTION = click.option(
    "--clock-option", "clock_option", multiple=True, metavar="KEY=VALUE",
    help="A setting of agent-sync's clock over --clock's, VALUE as JSON; repeatable. E.g. lead=0.3, "
         "'filter_options={\"bins\": 800}' (the keys: teleprim.sharing.clocks.CLOCK_KEYS, FILTER_KEYS).")
#: Option bounds of ``reproduce`` (its length is bounded by MAX_ROLLOUT_STEPS as well).
MIN_DT, MAX_DT, MAX_TAU, MAX_CYCLES = 1e-6, 10.0, 1e3, 1e4
PATH = click.Path(path_type=Path, dir_okay=False)
#: Seeds of numpy's generators, as 32-bit integers (the same range on every platform).
SEED = click.IntRange(0, 2**32 - 1)
#: The inputs of the running command, named in messages about numeric errors.
_INPUTS: list[Path] = []


def _plan(inputs=(), outputs=(), folders=()) -> None:
    """Check the command's paths before any work (:func:`teleprim.io.check_outputs`)."""
    from teleprim import io as tio

    inputs = [Path(p) for p in inputs if p is not None]
    _INPUTS[:] = inputs
    tio.check_outputs(inputs, [p for p in outputs if p is not None], [p for p in folders if p is not None])


def _check_range(option: str, value, lo, hi, what: str = "") -> None:
    """One-line error unless ``lo <= value <= hi`` (finite); ``what`` describes the value."""
    import math

    if value is None:
        return
    if not (isinstance(value, int) or math.isfinite(value)) or not lo <= value <= hi:
        raise TeleprimError(f"{option} must be {what + ' ' if what else ''}in [{lo:g}, {hi:g}], not {value}")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="teleprim")
def app() -> None:
    """Motion primitives from asynchronous teleoperated demonstrations."""


def _parse_vector(text: str | None, n: int, what: str):
    import numpy as np

    if text is None:
        return None
    try:
        v = np.array([float(p) for p in text.split(",")], dtype=float)
    except ValueError:
        raise TeleprimError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise TeleprimError(f"{what} must be {n} comma-separated finite numbers, got {text!r}")
    return v


class _Progress:
    """EM progress on a terminal; silent otherwise."""

    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.total = total
        self._bar: Progress | None = None

    def __enter__(self) -> Self:
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn

            self._bar = Progress(TextColumn("EM"), BarColumn(), TextColumn("{task.description}"),
                                 transient=True)
            self._bar.start()
            self._task = self._bar.add_task("", total=self.total)
        return self

    def __call__(self, iteration: int, log_lik: float) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=iteration,
                             description=f"iteration {iteration}, log-likelihood {log_lik:.6g}")

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


#: The options of commands that read demos from ROS 2 bags (learn, compare):
#: :class:`teleprim.data.rosbag.BagSelection`'s fields.
_BAG_OPTIONS = (
    click.option("--topic", default=None, help="ROS 2 bags: the topic of the demonstration (e.g. /ee_pose)."),
    click.option("--frame", default=None, help="ROS 2 bags, transforms (TFMessage, TransformStamped): PARENT/CHILD."),
    click.option("--joints", default=None, help="ROS 2 bags, JointState: the joints to keep, a,b,c (default: all)."),
    click.option("--time", "time_source", type=LibraryChoice("teleprim.data.rosbag", "TIME_SOURCES"), default=None,
                 help="ROS 2 bags: the header stamp (default) or the bag's receive time."),
    click.option("--split-gap", type=float, default=None,
                 help="ROS 2 bags: a new demo where samples are more than this many seconds apart."),
    click.option("--split-topic", default=None, help="ROS 2 bags: a new demo at every message on this topic."),
    click.option("--units", type=LibraryChoice("teleprim.data.rosbag", "UNITS"), default=None,
                 help="ROS 2 bags: the demos' unit, m (as in the bag, REP 103) or mm (converted)."),
)


def _bag_options(command):
    for option in reversed(_BAG_OPTIONS):
        command = option(command)
    return command


def _bag_selection(topic, frame, joints, time_source, split_gap, split_topic, units) -> dict:
    """The bag options given, as :func:`teleprim.data.demos.load_demos`' keyword arguments."""
    given = (("topic", topic), ("frame", frame), ("time", time_source), ("split_gap", split_gap),
             ("split_topic", split_topic), ("units", units),
             ("joints", None if joints is None else joints.split(",")))
    return {k: v for k, v in given if v is not None}


@app.command()
@click.argument("demos", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=PATH, help="Model file to write (JSON).")
@click.option("--kind", type=KIND, default="rhythmic", show_default=True)
@click.option("--method", type=LibraryChoice("teleprim.learning.model", "METHODS"), default="em", show_default=True,
              help="em: the asynchronous EM that aligns and encodes at once.")
@click.option("--components", type=int, default=None,
              help="GMM components K, 1 to 1000 (default: 3.5 per motion segment of the reference).")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--samples", type=int, default=1000, show_default=True,
              help="Samples per demo after re-sampling, 20 to 20000.")
@click.option("--reference", type=int, default=None, help="Reference demo, 0-based (default: minimum jerk).")
@click.option("--alignment", type=LibraryChoice("teleprim.learning.async_em", "ALIGNMENTS"), default="sequence",
              show_default=True, help="EM phase update: sequence, or literal as printed in the paper.")
@click.option("--retime/--no-retime", default=None,
              help="EM: refit the GMM to the demos re-timed by the estimated phases, their forcing terms "
                   "computed in the reference's time (default: on with --alignment sequence).")
@click.option("--encoding", type=LibraryChoice("teleprim.learning.learn", "ENCODINGS"), default=None,
              help="The final GMM once every phase is known: tiled (components tile the phase, each "
                   "holding every demo; default for discrete) or em (the only choice for rhythmic).")
@click.option("--phases", type=PATH, default=None, help="Also write every sample's estimated phase (CSV).")
@_bag_options
@click.option("-q", "--quiet", is_flag=True, help="No progress display.")
def learn(demos, output, kind, method, components, seed, samples, reference, alignment, retime, encoding,
          phases, topic, frame, joints, time_source, split_gap, split_topic, units, quiet) -> None:
    """Learn a motion primitive from demonstrations (CSV, NPZ or ROS 2 bags)."""
    from teleprim.data.demos import load_demos
    from teleprim.learning.learn import MAX_COMPONENTS, MAX_ITER, MAX_SAMPLES
    from teleprim.learning.learn import learn as learn_model
    from teleprim.learning.phases import phases_table

    _check_range("--samples", samples, 20, MAX_SAMPLES)
    _check_range("--components", components, 1, MAX_COMPONENTS)
    bag_options = _bag_selection(topic, frame, joints, time_source, split_gap, split_topic, units)
    if not bag_options:  # a bag may be split into several demos: learn() checks the index then
        _check_range("--reference", reference, 0, len(demos) - 1)
    from teleprim.data.rosbag import input_files

    inputs = input_files(demos)  # a bag folder's own files too: no output may replace them
    _plan(inputs, [output, phases])
    loaded = load_demos(demos, **bag_options)
    with _Progress(not quiet, MAX_ITER) as progress:
        model = learn_model(loaded, kind=kind, method=method, components=components, seed=seed,
                            n_samples=samples, reference=reference, alignment=alignment,
                            retimed=retime, encoding=encoding, progress=progress)
    from teleprim import io as tio

    outputs = [(output, model.to_json())]
    if phases is not None:
        outputs.append((phases, tio.csv_text(*phases_table(model, loaded))))
    tio.write_all(outputs, inputs=inputs)
    if not quiet:
        tr = model.training
        retimed = ", forcing terms re-timed" if tr.retimed else ""
        click.echo(f"learned {model.kind} primitive, K={tr.components}, reference demo "
                   f"{tr.reference}, {tr.iterations} EM iterations{retimed} -> {output}", err=True)


@app.command()
@click.argument("model_path", metavar="MODEL.json", type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=PATH, help="Trajectory to write (CSV: t,s,DOFs).")
@click.option("--start", default=None, help="Start position X,Y,... (default: the reference demo's).")
@click.option("--goal", default=None, help="Discrete: new goal; rhythmic: new centre.")
@click.option("--cycles", type=float, default=1.0, show_default=True,
              help=f"Rhythmic: cycles to reproduce, up to {MAX_CYCLES:g}.")
@click.option("--dt", type=float, default=0.01, show_default=True,
              help=f"Time step, seconds, {MIN_DT:g} to {MAX_DT:g}.")
@click.option("--tau", type=float, default=1.0, show_default=True,
              help=f"Temporal scaling (2 = twice as fast), {1 / MAX_TAU:g} to {MAX_TAU:g}.")
@click.option("--translate", is_flag=True,
              help="Discrete: move the goal with --start (translate the whole movement); "
                   "default: a new start keeps the learned goal.")
def reproduce(model_path, output, start, goal, cycles, dt, tau, translate) -> None:
    """Reproduce the learned motion autonomously (at most 200,000 steps)."""
    from teleprim import io as tio
    from teleprim.learning.model import load_model

    _check_range("--dt", dt, MIN_DT, MAX_DT)
    _check_range("--tau", tau, 1 / MAX_TAU, MAX_TAU)
    _check_range("--cycles", cycles, 0, MAX_CYCLES)
    if cycles <= 0:
        raise TeleprimError(f"--cycles must be positive, not {cycles:g}")
    _plan([model_path], [output])
    model = load_model(model_path)
    x0 = _parse_vector(start, model.n_dofs, "--start")
    g = _parse_vector(goal, model.n_dofs, "--goal")
    if translate and g is not None:
        raise TeleprimError("--translate moves the goal with --start; give --goal or --translate, not both")
    try:
        r = model.reproduce(start=x0, goal=g, cycles=cycles, dt=dt, tau=tau, translate=translate)
    except TeleprimError as exc:
        # The library names its parameters; the user typed options, checked against this model.
        text = str(exc)
        if text.split("[")[0].split(" ")[0] in ("start", "goal", "tau", "dt", "cycles"):
            text = "--" + text
        raise TeleprimError(f"{model_path}: {text}") from None
    tio.write_all([(output, tio.csv_text(["t", "s", *model.names], [r.t, r.s, *r.X.T]))], inputs=[model_path])


@app.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--demos", type=int, default=4, show_default=True, help="Number of demonstrations, 1 to 1000.")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--overwrite", is_flag=True,
              help="Replace a dataset already in OUTDIR (its other demo_NN.csv files are removed).")
def synth(outdir, demos, seed, overwrite) -> None:
    """Write synthetic teleoperated peg-in-hole demonstrations, the rig and the ground truth."""
    from teleprim.data.synth import (
        MAX_DEMOS,
        check_dataset_folder,
        synthesize,
        write_dataset,
    )

    _check_range("--demos", demos, 1, MAX_DEMOS)
    _plan(folders=[outdir])
    check_dataset_folder(outdir, overwrite)
    paths = write_dataset(synthesize(n_demos=demos, seed=seed), outdir, overwrite=overwrite)
    click.echo(f"wrote {len(paths)} demos, rig.json and truth/ to {outdir}", err=True)


@app.command()
@click.argument("shape")
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--demos", type=int, default=None, help="The first N of the shape's 7 demos (default: all).")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seeds the re-timing.")
@click.option("--retime/--no-retime", default=True, show_default=True,
              help="Re-time every demo into an asynchronous one (random warp, two hesitations).")
@click.option("--overwrite", is_flag=True,
              help="Replace a dataset already in OUTDIR (its other demo_NN.csv files are removed).")
def lasa(shape, outdir, demos, seed, retime, overwrite) -> None:
    """Write a LASA handwriting SHAPE's demos and their ground truth (needs teleprim[lasa])."""
    from teleprim.data.lasa import lasa_dataset, write_lasa
    from teleprim.data.synth import check_dataset_folder

    _plan(folders=[outdir])
    check_dataset_folder(outdir, overwrite)
    paths = write_lasa(lasa_dataset(shape, n_demos=demos, seed=seed, retimed=retime), outdir, overwrite=overwrite)
    click.echo(f"wrote {len(paths)} demos of {shape} and truth/ to {outdir}", err=True)


@app.command()
@click.argument("demos", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", "outdir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder to write metrics.json, metrics.md and the figures to.")
@click.option("--kind", type=KIND, default="rhythmic", show_default=True)
@click.option("--rig", "rig_path", type=PATH, default=None, help="Rig file (JSON): score holes and collisions.")
@click.option("--truth", "truth_dir", type=click.Path(path_type=Path), default=None,
              help="Ground truth folder of synthetic data (teleprim synth): path and alignment errors.")
@click.option("--components", type=int, default=None,
              help="GMM components K for every method, 1 to 1000 (default: the EM's rule).")
@click.option("--seed", type=SEED, default=0, show_default=True)
@_bag_options
@click.option("-q", "--quiet", is_flag=True, help="Do not print the metrics table.")
def compare(demos, outdir, kind, rig_path, truth_dir, components, seed, topic, frame, joints, time_source,
            split_gap, split_topic, units, quiet) -> None:
    """Compare the asynchronous EM with the DTW baselines (the paper's Fig. 4)."""
    from teleprim.data.demos import load_demos, said_units
    from teleprim.data.rosbag import input_files
    from teleprim.evaluation.compare import compare as run_compare
    from teleprim.evaluation.compare import metrics_table
    from teleprim.learning.learn import MAX_COMPONENTS

    _check_range("--components", components, 1, MAX_COMPONENTS)
    truth_inputs = []
    if truth_dir is not None:
        from teleprim.data.synth import truth_files

        truth_inputs = truth_files(truth_dir)
    inputs = [*input_files(demos), rig_path, *truth_inputs]
    _plan(inputs, folders=[outdir])
    loaded = load_demos(demos, **_bag_selection(topic, frame, joints, time_source, split_gap, split_topic, units))
    rig = None
    if rig_path is not None:
        from teleprim.task.rig import Rig, check_units, rig_label

        rig = Rig.load(rig_path)
        said = said_units(loaded)
        check_units(said.units if said else None, rig, said.source if said else "", rig_label(rig_path))
    truth = None
    if truth_dir is not None:
        from teleprim.data.synth import load_truth

        truth = load_truth(truth_dir)
    result = run_compare(loaded, kind=kind, rig=rig, truth=truth, components=components, seed=seed)
    from teleprim import io as tio
    from teleprim.report.plots import comparison_files

    # Everything is rendered before the first file is written.
    tio.write_folder(outdir, comparison_files(loaded, result, outdir, rig), inputs=[p for p in inputs if p])
    if not quiet:
        click.echo(metrics_table(result), nl=False)
    click.echo(f"compared {', '.join(result.methods)} with K={result.settings['components']} -> {outdir}",
               err=True)

def _simulation_inputs(model_path: Path, rig_path: Path | None, operator_axes: str):
    """The model, the rig (default: ``teleprim synth``'s) and the operator's axes, checked
    against each other: the simulated slave moves the rig's three axes."""
    from teleprim.learning.model import load_model
    from teleprim.task.rig import Rig, check_units, rig_label

    model = load_model(model_path)
    axes = tuple(a.strip() for a in operator_axes.split(",") if a.strip())
    if not axes:
        raise TeleprimError("--operator-axes must name at least one axis")
    twice = sorted({a for a in axes if axes.count(a) > 1})
    if twice:
        raise TeleprimError(f"--operator-axes: {', '.join(twice)} given more than once")
    unknown = [a for a in axes if a not in model.names]
    if unknown:
        raise TeleprimError(f"--operator-axes: {', '.join(unknown)} not among the model's DOFs "
                            f"({', '.join(model.names)})")
    if rig_path is not None:
        rig = Rig.load(rig_path)
    else:
        from teleprim.data.synth import synth_rig

        rig = synth_rig()
    if model.n_dofs != 3 or sorted(model.names) != sorted((*rig.plane_axes, rig.insert_axis)):
        raise TeleprimError(f"{model_path}: the simulated slave needs the rig's 3 axes as the model's DOFs, "
                            f"got {', '.join(model.names)}")
    check_units(model.units, rig, str(model_path), rig_label(rig_path))
    return model, rig, axes


def _check_study_options(subjects: int, trials: int, workers: int | None) -> None:
    from teleprim.evaluation.study import MAX_SUBJECTS, MAX_TRIALS, MAX_WORKERS

    _check_range("--subjects", subjects, 1, MAX_SUBJECTS)
    _check_range("--trials", trials, 1, MAX_TRIALS)
    _check_range("--workers", workers, 1, MAX_WORKERS)


@app.command()
@click.argument("model_path", metavar="MODEL.json", type=click.Path(path_type=Path))
@click.option("--mode", type=LibraryChoice("teleprim.sim.session", "MODES"),
              default="agent-sync", show_default=True)
@click.option("--operator", "operator_spec", default=None,
              help="Operator: a recording to replay (CSV/NPZ) or 'reactive' (a simulated person).")
@click.option("--operator-axes", default="y", show_default=True, help="Axes the operator drives, e.g. y or x,y.")
@click.option("--speed", type=float, default=1.0, show_default=True, help="Replay speed factor, 0.05 to 20.")
@click.option("--autonomous-after", type=float, default=None,
              help="Switch to full autonomy after this fraction of the run (0..1).")
@click.option("--rig", "rig_path", type=PATH, default=None,
              help="Rig file (JSON); default: the rig of teleprim synth.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seeds the reactive operator.")
@click.option("-o", "--output", required=True, type=PATH, help="Run to write (CSV).")
@click.option("--metrics", "metrics_path", type=PATH, default=None, help="Also write the run's measures (JSON).")
@click.option("--mcap", "mcap_path", type=PATH, default=None,
              help="Also write the run as MCAP for Foxglove (the scene, the peg's pose, clock, force, commands).")
@CLOCK_OPTION
@CLOCK_SETTING_OPTION
def simulate(model_path, mode, operator_spec, operator_axes, speed, autonomous_after, rig_path, seed, output,
             metrics_path, mcap_path, clock, clock_option) -> None:
    """Simulate shared teleoperation with the MuJoCo slave and a simulated operator."""
    import json

    from teleprim import io as tio
    from teleprim.sharing.clocks import parse_clock_settings
    from teleprim.sharing.loop import get_mode
    from teleprim.sim.operators import SPEED_RANGE, load_operator
    from teleprim.sim.registry import make_operator
    from teleprim.sim.session import run_session

    clock_settings = parse_clock_settings(clock_option)
    _check_range("--speed", speed, *SPEED_RANGE, what="a positive number")
    _check_range("--autonomous-after", autonomous_after, 0.0, 1.0, what="a fraction")
    recording = operator_spec if operator_spec not in (None, "reactive") else None
    _plan([model_path, rig_path, recording], [output, metrics_path, mcap_path])
    model, rig, axes = _simulation_inputs(model_path, rig_path, operator_axes)
    operator = None
    if get_mode(mode).needs_operator:
        if operator_spec is None:
            raise TeleprimError(f"--mode {mode} needs --operator (a recording or 'reactive')")
        if operator_spec == "reactive":
            operator = make_operator("reactive", model=model, rig=rig, seed=seed)
        else:
            rec = load_operator(operator_spec)
            if tuple(rec.names) != tuple(model.names):
                raise TeleprimError(f"{operator_spec}: columns {', '.join(rec.names)} differ from the model's "
                                    f"DOFs {', '.join(model.names)}")
            operator = make_operator("replay", recording=rec, speed=speed)
    result = run_session(model, mode, rig, operator, axes, autonomous_after=autonomous_after, seed=seed,
                         agent_options=get_mode(mode).agent_options(clock=clock, clock_settings=clock_settings))
    header, cols = result.columns()
    outputs: list[tuple[Path, str | bytes | tio.Writer]] = [(output, tio.csv_text(header, cols))]
    if metrics_path is not None:
        outputs.append((metrics_path, json.dumps(tio.json_ready(result.metrics()), indent=2) + "\n"))
    if mcap_path is not None:
        from teleprim.interfaces.foxglove import mcap_writer

        outputs.append((mcap_path, mcap_writer(result, rig, mcap_path)))  # streamed, staged with the rest
    tio.write_all(outputs, inputs=_INPUTS)
    m = result.metrics()
    click.echo(f"{mode}: {m['execution_time']:.2f} s, holes {m['holes_inserted']}, collisions {m['collisions']}, "
               f"missed {m['missed_holes']} -> {output}", err=True)


def _serve_workspace(rig_path: Path | None, workspace: str | None, model, model_path, scale: float):
    """The box of ``--rig`` (model units; the rig's unit must be the model's) or
    ``--workspace`` (metres), or None; and the rig itself (its bores), or None."""
    from teleprim.task.rig import Rig, check_units, rig_label
    from teleprim.task.workspace import Workspace

    names = model.names

    if rig_path is not None and workspace is not None:
        raise TeleprimError("give --rig or --workspace, not both")
    if rig_path is not None:
        rig = Rig.load(rig_path)
        check_units(model.units, rig, str(model_path), rig_label(rig_path))
        if sorted(names) != sorted((*rig.plane_axes, rig.insert_axis)):
            raise TeleprimError(f"{rig_path}: the rig's axes differ from the model's DOFs {', '.join(names)}")
        return Workspace.from_rig(rig, names), rig
    if workspace is not None:
        return Workspace.from_bounds(_parse_vector(workspace, 6, "--workspace"), scale), None
    return None, None


@app.command()
@click.argument("model_path", metavar="MODEL.json", type=click.Path(path_type=Path))
@click.option("--ros2", is_flag=True, help="Serve over ROS 2 topics (DDS, Cyclone); the only transport so far.")
@click.option("--mode", type=LibraryChoice("teleprim.sim.session", "MODES"),
              default="agent-sync", show_default=True)
@click.option("--operator-axes", default="y", show_default=True, help="Axes the operator drives, e.g. y or x,y.")
@click.option("--rate", type=float, default=500.0, show_default=True, help="Control cycles per second, 10 to 2000.")
@click.option("--domain-id", type=click.IntRange(0, 232), default=None,
              help="ROS_DOMAIN_ID, 0 to 232 (default: $ROS_DOMAIN_ID, else 0).")
@click.option("--pose-topic", default="/teleprim/slave_pose", show_default=True, help="In: the robot's PoseStamped.")
@click.option("--operator-topic", default="/teleprim/operator_twist", show_default=True,
              help="In: the master's TwistStamped.")
@click.option("--command-topic", default="/teleprim/slave_twist", show_default=True,
              help="Out: the merged TwistStamped (e.g. MoveIt Servo's delta_twist_cmds).")
@click.option("--status-topic", default="/teleprim/status", show_default=True, help="Out: status (String, JSON).")
@click.option("--estop-topic", default="/teleprim/estop", show_default=True, help="In: Bool, true halts.")
@click.option("--reset-topic", default="/teleprim/reset", show_default=True, help="In: Empty, releases the e-stop.")
@click.option("--frame", default="base_link", show_default=True, help="frame_id of the commands.")
@click.option("--units", type=click.Choice(["m", "mm"]), default=None,
              help="The model's unit (default: the model file's, if m or mm); ROS 2 is in metres.")
@click.option("--rig", "rig_path", type=PATH, default=None,
              help="Rig file (JSON): its box bounds the robot, and the agent does not drag a peg the operator "
                   "holds in one of its bores out sideways (agent-sync).")
@click.option("--workspace", default=None, help="Box X0,Y0,Z0,X1,Y1,Z1 (m) that bounds the robot.")
@click.option("--velocity-limit", type=float, default=None,
              help="Bound on each axis of a command (m/s; default 250 model units/s).")
@click.option("--tracking-threshold", type=float, default=None,
              help="Lag of the robot behind the agent (m) that halts the agent's clock "
                   "(default: 2 model units + 10 ms at the velocity limit).")
@click.option("--loopback", is_flag=True, help="Keep DDS on 127.0.0.1 (unicast discovery), for one machine.")
@click.option("--priority", type=int, default=None,
              help="Run the loop under SCHED_FIFO at this priority (1 to 99; needs CAP_SYS_NICE).")
@click.option("--duration", type=float, default=None, help="Stop after this many seconds (default: until interrupted).")
@CLOCK_OPTION
@CLOCK_SETTING_OPTION
def serve(model_path, ros2, mode, operator_axes, rate, domain_id, pose_topic, operator_topic, command_topic,
          status_topic, estop_topic, reset_topic, frame, units, rig_path, workspace, velocity_limit,
          tracking_threshold, loopback, priority, duration, clock, clock_option) -> None:
    """Share control of a robot with the learned agent, live (ROS 2 topics over DDS)."""
    from teleprim.learning.model import load_model
    from teleprim.sharing.clocks import parse_clock_settings

    clock_settings = parse_clock_settings(clock_option)
    if not ros2:
        raise TeleprimError("serve needs a transport: --ros2")
    import importlib.util

    if importlib.util.find_spec("cyclonedds") is None:
        raise TeleprimError("serve --ros2 needs Eclipse Cyclone DDS's Python binding: pip install 'teleprim[ros2]'")
    _check_range("--rate", rate, 10, 2000)
    _check_range("--velocity-limit", velocity_limit, 1e-6, 100, what="a speed (m/s)")
    _check_range("--tracking-threshold", tracking_threshold, 1e-6, 10, what="a distance (m)")
    _check_range("--duration", duration, 0, 1e7, what="seconds")
    if domain_id is None:
        env = os.environ.get("ROS_DOMAIN_ID", "0").strip() or "0"
        if not env.isdigit() or int(env) > 232:
            raise TeleprimError(f"ROS_DOMAIN_ID must be an integer in [0, 232], got {env!r}")
        domain_id = int(env)
    _plan([model_path, rig_path])
    model = load_model(model_path)
    if units is None:
        if model.units not in ("m", "mm"):
            raise TeleprimError(f"{model_path}: the model's units are {model.units!r}; say --units m or mm")
        units = model.units
    axes = tuple(a.strip() for a in operator_axes.split(",") if a.strip())
    from teleprim.interfaces.ros2.serve import UNITS, Ros2Server, ServeOptions, Topics

    scale = UNITS[units]
    box, rig = _serve_workspace(rig_path, workspace, model, model_path, scale)
    options = ServeOptions(
        mode=mode, operator_axes=axes, rate=rate, domain_id=domain_id,
        topics=Topics(pose_topic, operator_topic, command_topic, status_topic, estop_topic, reset_topic),
        frame=frame, units=units, workspace=box, bores=rig,
        tracking_threshold=None if tracking_threshold is None else tracking_threshold * scale, clock=clock,
        clock_settings=clock_settings, **({} if velocity_limit is None else {"velocity_limit": velocity_limit * scale}))
    if loopback:
        from teleprim.interfaces.ros2.dds import use_loopback

        use_loopback()
    if priority is not None:
        from teleprim.interfaces.ros2.tools import realtime

        realtime(priority)  # before the participant: DDS's receive threads inherit it
    server = Ros2Server(model, options)
    click.echo(f"serve: {mode} on ROS 2 domain {domain_id}, {rate:g} Hz; {pose_topic} + {operator_topic} -> "
               f"{command_topic}", err=True)
    last = server.run(duration)
    c = last["counters"]
    click.echo(f"serve: {c['cycles']} cycles, {c['published']} commands published ({c['zero_commands']} zero), "
               f"{c['poses']} poses, {c['operator']} operator twists, {c['overruns']} overruns", err=True)


class _TrialProgress:
    """A progress bar over trials on a terminal; silent otherwise."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty()
        self._bar: Progress | None = None

    def __enter__(self) -> Self:
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn(self.label), BarColumn(), MofNCompleteColumn(),
                                 TimeRemainingColumn(), transient=True)
            self._bar.start()
            self._task = self._bar.add_task("", total=None)
        return self

    def __call__(self, done: int, total: int) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


def study_table(result) -> str:
    """The study's per-mode summary and statistics as Markdown (:mod:`teleprim.report.study_text`)."""
    from teleprim.report.study_text import study_markdown

    return study_markdown(result)


def _check_datasets_options(model_path, datasets, data_seed, rig_path, subjects, trials, seed) -> None:
    from teleprim.evaluation.study import MAX_DATASETS, MAX_SESSIONS, STUDY_MODES

    if datasets is None:
        if model_path is None:
            raise TeleprimError("study: give MODEL.json, or --datasets N to learn N synthetic data sets")
        if data_seed is not None:
            raise TeleprimError("--data-seed needs --datasets")
        return
    if model_path is not None:
        raise TeleprimError(f"study: give MODEL.json ({model_path}) or --datasets, not both")
    if rig_path is not None:
        raise TeleprimError("--rig: the synthetic data sets of --datasets use teleprim synth's rig")
    _check_range("--datasets", datasets, 1, MAX_DATASETS)
    sessions = datasets * subjects * trials * len(STUDY_MODES)
    if sessions > MAX_SESSIONS:
        raise TeleprimError(f"--datasets {datasets} x --subjects {subjects} x --trials {trials} x "
                            f"{len(STUDY_MODES)} modes is {sessions} sessions, more than {MAX_SESSIONS}")
    for option, first in (("--seed", seed), ("--data-seed", data_seed or 0)):
        if first + datasets - 1 > 2**32 - 1:
            raise TeleprimError(f"{option} + --datasets - 1 must be below 2^32, not {first + datasets - 1}")


@app.command()
@click.argument("model_path", metavar="[MODEL.json]", required=False, type=click.Path(path_type=Path))
@click.option("--datasets", type=int, default=None,
              help="Instead of MODEL.json: learn this many synthetic data sets (1 to 100) and use them as units.")
@click.option("--data-seed", type=SEED, default=None,
              help="Generator seed of the first data set (default 0); data set d uses it + d.")
@click.option("--subjects", type=int, default=8, show_default=True, help="Simulated subjects, 1 to 1000.")
@click.option("--trials", type=int, default=4, show_default=True, help="Trials per subject and mode, 1 to 100.")
@click.option("--rig", "rig_path", type=PATH, default=None, help="Rig file (JSON); default: the rig of teleprim synth.")
@click.option("--operator-axes", default="y", show_default=True, help="The operator's axes in the shared modes.")
@click.option("--seed", type=SEED, default=0, show_default=True,
              help="Seeds the subjects and sessions (data set d: seed + d).")
@click.option("--workers", type=int, default=None, help="Local processes, 1 to 64 (default: one per CPU).")
@click.option("-o", "--output", "outdir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder for study.json, study.md and the figures.")
@CLOCK_OPTION
@CLOCK_SETTING_OPTION
def study(model_path, datasets, data_seed, subjects, trials, rig_path, operator_axes, seed, workers, outdir,
          clock, clock_option) -> None:
    """A simulated user study: human-only, human-synchronized and agent-synchronized, with
    95 % confidence intervals and paired tests over subjects (one MODEL.json) or data sets."""
    from teleprim import io as tio
    from teleprim.evaluation.study import run_dataset_study, run_study
    from teleprim.sharing.clocks import parse_clock_settings

    clock_settings = parse_clock_settings(clock_option)
    _check_study_options(subjects, trials, workers)
    _check_datasets_options(model_path, datasets, data_seed, rig_path, subjects, trials, seed)
    _plan([model_path, rig_path], folders=[outdir])
    if datasets is None:
        model, rig, axes = _simulation_inputs(model_path, rig_path, operator_axes)
        with _TrialProgress("trials") as progress:
            result = run_study(model, rig, subjects, trials, operator_axes=axes, seed=seed, workers=workers,
                               progress=progress, clock=clock, clock_settings=clock_settings)
    else:
        axes = tuple(a.strip() for a in operator_axes.split(",") if a.strip())
        with _TrialProgress("data sets, then trials") as progress:
            result = run_dataset_study(datasets, subjects, trials, operator_axes=axes, seed=seed,
                                       data_seed=data_seed or 0, workers=workers, clock=clock,
                                       clock_settings=clock_settings,
                                       progress=lambda step, done, total: progress(done, total))
    from teleprim.report.study_text import study_files

    tio.write_folder(outdir, study_files(result, outdir), inputs=_INPUTS)
    click.echo(study_table(result), nl=False)
    size = f"{datasets} data sets x " if datasets is not None else ""
    click.echo(f"{size}{subjects} subjects x {trials} trials x {len(result.modes)} modes in {result.wall_time:.0f} s "
               f"-> {outdir}", err=True)


@app.command()
@click.argument("sweep_path", metavar="SWEEP.toml", type=click.Path(path_type=Path))
@click.option("-o", "--output", "outdir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder for results.parquet, results.csv and the finished cells (a rerun resumes).")
@click.option("--workers", type=int, default=None,
              help="Local processes, or the CPUs of a local Ray instance, 1 to 64 (default: one per CPU).")
@click.option("--ray", "ray_address", is_flag=False, flag_value="", default=None, metavar="[ADDRESS]",
              help="Run the cells on Ray: a local instance, or the cluster at ADDRESS (needs teleprim[ray]).")
def sweep(sweep_path, outdir, workers, ray_address) -> None:
    """Run a grid of simulate or study runs (SWEEP.toml) into one table; resumable."""
    from teleprim.evaluation.sweep import parse_sweep, run_sweep

    _check_range("--workers", workers, 1, 64)
    _plan([sweep_path], folders=[outdir])
    spec = parse_sweep(sweep_path)
    _plan([sweep_path, *spec.inputs], folders=[outdir])
    backend = "processes" if ray_address is None else "ray"
    done = [0]

    def progress(n: int, total: int) -> None:
        done[0] = n
        bar(n, total)

    try:
        with _TrialProgress("cells") as bar:
            result = run_sweep(spec, outdir, backend=backend, workers=workers, address=ray_address or None,
                               progress=progress)
    except KeyboardInterrupt as exc:
        # main() prints the one line; the finished cells are this command's output so far.
        exc.outcome = (  # type: ignore[attr-defined]  # main() reads it with getattr
            f"{done[0]} finished cells are kept in {outdir / 'cells'}; run the same command to resume")
        raise
    errors = sum(r["error"] is not None for r in result.rows)
    click.echo(f"{len(result.rows)} cells ({result.reused} done before, {result.computed} run now, "
               f"{result.models_learned} models learned{f', {errors} refused by the library' if errors else ''}"
               f"{f', {result.stale} cells of other grids kept' if result.stale else ''}) in {result.wall_time:.0f} s "
               f"-> {outdir / 'results.parquet'}", err=True)


@app.command()
@click.option("-o", "--output", "outdir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("teleprim-demo"), show_default=True, help="Folder for report.html and the rest.")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--subjects", type=int, default=4, show_default=True, help="Simulated subjects in the study, 1 to 1000.")
@click.option("--trials", type=int, default=2, show_default=True, help="Trials per subject and mode, 1 to 100.")
@click.option("--workers", type=int, default=None, help="Processes for the study, 1 to 64 (default: one per CPU).")
def demo(outdir, seed, subjects, trials, workers) -> None:
    """The whole paper on synthetic data: learning, the Fig. 4 comparison, shared teleoperation
    (Fig. 9), a simulated study (Figs. 10-11), and OUTDIR/report.html."""
    from teleprim import io as tio
    from teleprim.evaluation.demo import run_demo
    from teleprim.report.demo import demo_files

    _check_study_options(subjects, trials, workers)
    _plan(folders=[outdir])
    with _StepProgress() as progress:
        result = run_demo(seed=seed, subjects=subjects, trials=trials, workers=workers, progress=progress)
        files = demo_files(result, outdir)
    tio.write_folder(outdir, files)
    t = sum(result.timings.values())
    click.echo(f"wrote {outdir / 'report.html'}, metrics.json and {sum(str(p).endswith('.png') for p, _ in files)} "
               f"figures in {t:.0f} s", err=True)



#: ``teleprim console --foxglove``'s port when none is given (the console's own is 8765,
#: Foxglove's usual port).
FOXGLOVE_PORT = 8766


def _console_inputs(model_path: Path | None, rig_path: Path | None):
    """The console's model (or None) and rig (default: ``teleprim synth``'s), checked against
    each other: the simulated slave moves the rig's three axes."""
    from teleprim.task.rig import Rig

    if rig_path is not None:
        rig = Rig.load(rig_path)
    else:
        from teleprim.data.synth import synth_rig

        rig = synth_rig()
    model = None
    if model_path is not None:
        from teleprim.learning.model import load_model

        model = load_model(model_path)
        if model.n_dofs != 3 or sorted(model.names) != sorted((*rig.plane_axes, rig.insert_axis)):
            raise TeleprimError(f"{model_path}: the simulated slave needs the rig's 3 axes as the model's DOFs, "
                                f"got {', '.join(model.names)}")
        from teleprim.task.rig import check_units, rig_label

        check_units(model.units, rig, str(model_path), rig_label(rig_path))
    return model, rig


@app.command()
@click.option("--model", "model_path", type=PATH, default=None,
              help="Model file (JSON) the agent shares control with (default: none, human-only until one is learned).")
@click.option("--rig", "rig_path", type=PATH, default=None, help="Rig file (JSON); default: the rig of teleprim synth.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("teleprim-console"), show_default=True,
              help="Folder for the recorded demos, learned models, trials and studies.")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on (loopback unless --allow-remote).")
@click.option("--port", type=int, default=8765, show_default=True, help="Port, 0 to 65535 (0: a free one).")
@click.option("--token", default=None, help="The secret in the page's URL (default: a random one).")
@click.option("--allow-remote", is_flag=True,
              help="Listen on a non-loopback --host: anyone who reaches it with the token can drive the slave.")
@click.option("--foxglove", "foxglove_port", type=int, default=None, is_flag=False, flag_value=FOXGLOVE_PORT,
              help=f"Also serve the live state to Foxglove (ws://127.0.0.1:PORT, loopback only; "
                   f"PORT {FOXGLOVE_PORT} if not given).")
@CLOCK_OPTION
@CLOCK_SETTING_OPTION
def console(model_path, rig_path, data_dir, host, port, token, allow_remote, foxglove_port, clock,
            clock_option) -> None:
    """The operator's station in the browser: the slave and the agent live, demos, learning,
    shared-control trials and the user study (prints the page's URL; Ctrl-C stops it)."""
    from teleprim.interfaces.console.server import ConsoleServer, FoxgloveState, is_loopback
    from teleprim.sharing.clocks import parse_clock_settings

    clock_settings = parse_clock_settings(clock_option)
    if not is_loopback(host) and not allow_remote:
        raise TeleprimError(f"--host {host} is not a loopback address: other machines could drive the slave; "
                            "add --allow-remote to listen there anyway")
    _check_range("--port", port, 0, 65535)
    _check_range("--foxglove", foxglove_port, 0, 65535)
    if token is not None and len(token) < 8:
        raise TeleprimError("--token must have at least 8 characters")
    # Learning in the console writes DATA/model.json: never over the model it started with.
    _plan([model_path, rig_path], [data_dir / "model.json"], folders=[data_dir])
    model, rig = _console_inputs(model_path, rig_path)
    from teleprim.interfaces.console.runtime import ConsoleSession

    session = ConsoleSession(rig, model, data_dir, agent_clock=clock, agent_clock_settings=clock_settings)
    live = None
    try:
        sinks = []
        if foxglove_port is not None:
            from teleprim.interfaces.foxglove import FoxgloveLive

            # Loopback whatever --host: Foxglove's protocol has no token.
            live = FoxgloveLive(rig, session.names, "127.0.0.1", foxglove_port)
            sinks.append(FoxgloveState(live, session.names))
        server = ConsoleServer(session, token, host, port, allow_remote=allow_remote, sinks=sinks)
        session.start()
        if server.warning:
            click.echo(server.warning, err=True)
        if live is not None:
            click.echo(f"Foxglove: ws://127.0.0.1:{live.port}", err=True)
        click.echo(server.url)  # alone on stdout, for scripts; Jupyter-style
        server.run()
    except KeyboardInterrupt as exc:
        # main() prints the one line; what the session wrote is in --data already.
        exc.outcome = f"the console stopped; its files are in {data_dir}"  # type: ignore[attr-defined]
        raise
    finally:
        session.close()
        if live is not None:
            live.close()
    click.echo(f"teleprim console stopped; its files are in {data_dir}", err=True)


class _StepProgress:
    """One progress bar per step of the main job, on a terminal; one line per step otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self._bar: Progress | None = None
        self._tasks: dict[str, TaskID] = {}
        self._announced: set[str] = set()

    def __enter__(self) -> Self:
        if self.tty:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self._bar = Progress(TextColumn("{task.description:22s}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn())
            self._bar.start()
        return self

    def __call__(self, step: str, done: int, total: int) -> None:
        if self._bar is None:
            if step not in self._announced:
                self._announced.add(step)
                click.echo(f"teleprim demo: {step} ...", err=True)
            return
        if step not in self._tasks:
            self._tasks[step] = self._bar.add_task(step, total=total)
        self._bar.update(self._tasks[step], completed=done, total=total)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


_OWNER_PID = os.getpid()


def _on_signal(signum: int, frame) -> None:
    """SIGINT/SIGTERM: stop the command, unless its outputs are already in place."""
    if os.getpid() != _OWNER_PID:
        # A forked worker before its own handlers are set: die quietly, the parent reports.
        if signum != signal.SIGINT:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
        return
    if outputs_committed():
        return  # the command has done its work; it finishes normally
    where = frame.f_code.co_filename if frame is not None else ""
    if (where.startswith("<frozen importlib") or os.path.basename(where) in ("weakref.py", "_weakrefset.py")
            or (frame is not None and frame.f_code.co_name == "__del__")
            or any(f"{os.sep}{p}{os.sep}" in where for p in ("numba", "llvmlite"))):
        # Inside the import machinery or a weakref callback (a module lock's, a
        # WeakValueDictionary's remove: seen with the console's second Ctrl-C) or a __del__, an
        # exception is printed as "Exception ignored" and lost; inside numba or llvmlite it may be in
        # Python called back from compiled code (llvmlite's ctypes callbacks, numba's
        # unpickling of a kernel's constants), where it is lost or becomes a SystemError
        # with a traceback (both seen with learn). Deliver the signal again once it is out
        # (after a cold compile, that is when the compile ends).
        import threading

        threading.Timer(0.01, os.kill, (os.getpid(), signum)).start()
        return
    raise Interrupted(signum)


def _where() -> str:
    names = [str(p) for p in _INPUTS]
    if not names:
        return "teleprim"
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def _guarded(argv: list[str] | None) -> int:
    """Run the command line under the numeric guard; map user-facing errors to status 2."""
    import numpy as np

    reset_committed()
    _INPUTS.clear()
    try:
        with warnings.catch_warnings():
            if not sys.warnoptions:  # a user's -W / PYTHONWARNINGS is respected
                # A dependency's warning on stderr would break the one-line contract: numeric
                # ones (RuntimeWarning) mean a result cannot be trusted, the rest are noise.
                warnings.simplefilter("ignore")
                warnings.filterwarnings("error", category=RuntimeWarning)
            args = list(sys.argv[1:] if argv is None else argv)
            with (np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"),
                  app.make_context("teleprim", args) as ctx):
                app.invoke(ctx)
    except TeleprimError as exc:
        return _error(_user_message(exc))
    except click.exceptions.Exit as exc:
        return int(exc.exit_code or 0)
    except click.ClickException as exc:
        # Click's usage errors span several lines; users get the one that matters.
        return _error(" ".join(exc.format_message().split()))
    except click.exceptions.Abort:
        return _error("aborted", 130)
    except (FloatingPointError, OverflowError, RuntimeWarning) as exc:
        return _error(f"{_where()}: numbers out of range for the computation ({_first_line(exc)})")
    except RecursionError:
        return _error(f"{_where()}: input nested too deeply to process")
    except MemoryError:
        return _error(f"{_where()}: not enough memory for this input and these options")
    except OSError as exc:
        name = exc.filename if exc.filename is not None else _where()
        return _error(f"{name}: {exc.strerror or _first_line(exc)}")
    return 0


#: The options that set the library's parameters, for messages that reach the user. The
#: library names its parameters (``n_samples``); the user typed an option (``--samples``).
PARAMETER_OPTIONS = {
    "seed": "--seed", "data_seed": "--data-seed", "n_samples": "--samples", "components": "--components",
    "reference": "--reference", "n_demos": "--demos", "datasets": "--datasets", "kind": "--kind",
    "method": "--method", "topic": "--topic", "frame": "--frame", "joints": "--joints", "time": "--time",
    "split_gap": "--split-gap", "split_topic": "--split-topic", "units": "--units",
    "host": "--host", "port": "--port", "token": "--token",
}


def _user_message(exc: TeleprimError) -> str:
    """``exc``'s line in the options' words.

    An :class:`~teleprim.errors.ArgumentError` about a parameter that an option sets: a
    message that starts with the parameter starts with the option instead (``n_demos must
    be ...`` -> ``--demos must be ...``); elsewhere in the line the option follows it
    (``lower n_samples`` -> ``lower n_samples (--samples)``).
    """
    import re

    text = str(exc)
    parameter = getattr(exc, "parameter", None)
    option = PARAMETER_OPTIONS.get(parameter) if parameter is not None else None
    if parameter is None or option is None:
        return text
    if re.match(rf"{re.escape(parameter)}\b", text):
        return option + text[len(parameter):]
    return re.sub(rf"\b{re.escape(parameter)}\b(?! \()", f"{parameter} ({option})", text)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _error(message: str, status: int = 2) -> int:
    click.echo(f"teleprim: error: {' '.join(message.split())}", err=True)
    return status


def main(argv: list[str] | None = None, pending: list[int] | None = None) -> int:
    """Entry point; returns the exit status.

    0 success, 2 bad input (one line on stderr), 130 / 143 interrupted by SIGINT / SIGTERM
    (one line; no output was replaced). A signal that arrives once the outputs are in place
    no longer stops the command: it has done its work and ends normally. ``pending``: signals
    the console script recorded before this was called (:mod:`teleprim.__main__`).
    """
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for s in previous:
            signal.signal(s, _on_signal)
        if pending:
            raise Interrupted(pending[0])
        return _guarded(argv)
    except KeyboardInterrupt as exc:  # Interrupted, or a Ctrl-C from outside
        for s in previous:
            signal.signal(s, signal.SIG_IGN)  # one message, however many signals follow
        signum = getattr(exc, "signum", signal.SIGINT)
        outcome = getattr(exc, "outcome", "no output was written")
        click.echo(f"teleprim: interrupted by {signal.Signals(signum).name}; {outcome}", err=True)
        return 128 + signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

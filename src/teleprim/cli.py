"""The ``teleprim`` command: a thin face over the library.

Parsing, progress display, messages and exit codes live here; algorithms do not. Errors
meant for users (:class:`~teleprim.errors.TeleprimError` and bad options) print one line on
stderr and exit with status 2; no output file is written then.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Self

import click
import numpy as np

from teleprim.errors import TeleprimError

KIND = click.Choice(["rhythmic", "discrete"])
PATH = click.Path(path_type=Path, dir_okay=False)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="teleprim")
def app() -> None:
    """Motion primitives from asynchronous teleoperated demonstrations."""


def _parse_vector(text: str | None, n: int, what: str) -> np.ndarray | None:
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
        self._bar = None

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


@app.command()
@click.argument("demos", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=PATH, help="Model file to write (JSON).")
@click.option("--kind", type=KIND, default="rhythmic", show_default=True)
@click.option("--method", type=click.Choice(["em", "dtw-gmr", "dtw-dmp"]), default="em", show_default=True,
              help="em: the asynchronous EM that aligns and encodes at once.")
@click.option("--components", type=int, default=None, help="GMM components K (default: 3.5 per motion segment of the reference).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--samples", type=int, default=1000, show_default=True, help="Samples per demo after re-sampling.")
@click.option("--reference", type=int, default=None, help="Reference demo, 0-based (default: minimum jerk).")
@click.option("--alignment", type=click.Choice(["sequence", "literal"]), default="sequence", show_default=True,
              help="EM phase update: sequence, or literal as printed in the paper.")
@click.option("--retime/--no-retime", default=None,
              help="EM: refit the GMM to the demos re-timed by the estimated phases, their forcing terms "
                   "computed in the reference's time (default: on with --alignment sequence).")
@click.option("--phases", type=PATH, default=None, help="Also write every sample's estimated phase (CSV).")
@click.option("-q", "--quiet", is_flag=True, help="No progress display.")
def learn(demos, output, kind, method, components, seed, samples, reference, alignment, retime, phases,
          quiet) -> None:
    """Learn a motion primitive from demonstrations."""
    from teleprim.data.demos import load_demos
    from teleprim.learning.learn import MAX_ITER
    from teleprim.learning.learn import learn as learn_model
    from teleprim.learning.phases import phases_table

    loaded = load_demos(demos)
    with _Progress(not quiet, MAX_ITER) as progress:
        model = learn_model(loaded, kind=kind, method=method, components=components, seed=seed,
                            n_samples=samples, reference=reference, alignment=alignment,
                            retimed=retime, progress=progress)
    from teleprim import io as tio

    outputs = [(output, model.to_json())]
    if phases is not None:
        outputs.append((phases, tio.csv_text(*phases_table(model, loaded))))
    tio.write_all(outputs)
    if not quiet:
        tr = model.training
        retimed = ", forcing terms re-timed" if tr["retimed"] else ""
        click.echo(f"learned {model.kind} primitive, K={tr['components']}, reference demo "
                   f"{tr['reference']}, {tr['iterations']} EM iterations{retimed} -> {output}", err=True)


@app.command()
@click.argument("model_path", metavar="MODEL.json", type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=PATH, help="Trajectory to write (CSV: t,s,DOFs).")
@click.option("--start", default=None, help="Start position X,Y,... (default: the reference demo's).")
@click.option("--goal", default=None, help="Discrete: new goal; rhythmic: new centre.")
@click.option("--cycles", type=float, default=1.0, show_default=True, help="Rhythmic: cycles to reproduce.")
@click.option("--dt", type=float, default=0.01, show_default=True, help="Time step, seconds.")
@click.option("--tau", type=float, default=1.0, show_default=True, help="Temporal scaling (2 = twice as fast).")
@click.option("--translate", is_flag=True,
              help="Discrete: move the goal with --start (translate the whole movement); "
                   "default: a new start keeps the learned goal.")
def reproduce(model_path, output, start, goal, cycles, dt, tau, translate) -> None:
    """Reproduce the learned motion autonomously."""
    from teleprim import io as tio
    from teleprim.learning.model import load_model

    model = load_model(model_path)
    if not (dt > 0 and np.isfinite(dt)):
        raise TeleprimError(f"--dt must be positive, not {dt}")
    if not (tau > 0 and np.isfinite(tau)):
        raise TeleprimError(f"--tau must be positive, not {tau}")
    if not (cycles > 0 and np.isfinite(cycles)):
        raise TeleprimError(f"--cycles must be positive, not {cycles}")
    x0 = _parse_vector(start, model.n_dofs, "--start")
    g = _parse_vector(goal, model.n_dofs, "--goal")
    if translate and g is not None:
        raise TeleprimError("--translate moves the goal with --start; give --goal or --translate, not both")
    r = model.reproduce(start=x0, goal=g, cycles=cycles, dt=dt, tau=tau, translate=translate)
    tio.write_csv(output, ["t", "s", *model.names], [r.t, r.s, *r.X.T])


@app.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--demos", type=int, default=4, show_default=True, help="Number of demonstrations.")
@click.option("--seed", type=int, default=0, show_default=True)
def synth(outdir, demos, seed) -> None:
    """Write synthetic teleoperated peg-in-hole demonstrations, the rig and the ground truth."""
    from teleprim.data.synth import synthesize, write_dataset

    if demos < 1:
        raise TeleprimError(f"--demos must be at least 1, not {demos}")
    paths = write_dataset(synthesize(n_demos=demos, seed=seed), outdir)
    click.echo(f"wrote {len(paths)} demos, rig.json and truth/ to {outdir}", err=True)


@app.command()
@click.argument("shape")
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--demos", type=int, default=None, help="The first N of the shape's 7 demos (default: all).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the re-timing.")
@click.option("--retime/--no-retime", default=True, show_default=True,
              help="Re-time every demo into an asynchronous one (random warp, two hesitations).")
def lasa(shape, outdir, demos, seed, retime) -> None:
    """Write a LASA handwriting SHAPE's demos and their ground truth (needs teleprim[lasa])."""
    from teleprim.data.lasa import lasa_dataset, write_lasa

    paths = write_lasa(lasa_dataset(shape, n_demos=demos, seed=seed, retimed=retime), outdir)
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
              help="GMM components K for every method (default: the EM's rule).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("-q", "--quiet", is_flag=True, help="Do not print the metrics table.")
def compare(demos, outdir, kind, rig_path, truth_dir, components, seed, quiet) -> None:
    """Compare the asynchronous EM with the DTW baselines (the paper's Fig. 4)."""
    from teleprim.data.demos import load_demos
    from teleprim.evaluation.compare import compare as run_compare
    from teleprim.evaluation.compare import metrics_table

    if outdir.exists() and not outdir.is_dir():
        raise TeleprimError(f"{outdir}: exists and is not a directory")
    loaded = load_demos(demos)
    rig = None
    if rig_path is not None:
        from teleprim.sim.rig import Rig

        rig = Rig.load(rig_path)
    truth = None
    if truth_dir is not None:
        from teleprim.data.synth import load_truth

        truth = load_truth(truth_dir)
    result = run_compare(loaded, kind=kind, rig=rig, truth=truth, components=components, seed=seed)
    from teleprim import io as tio
    from teleprim.report.plots import comparison_files

    # Everything is rendered before the first file is written.
    tio.write_all(comparison_files(loaded, result, outdir, rig))
    if not quiet:
        click.echo(metrics_table(result), nl=False)
    click.echo(f"compared {', '.join(result.methods)} with K={result.settings['components']} -> {outdir}",
               err=True)

def _simulation_inputs(model_path: Path, rig_path: Path | None, operator_axes: str):
    """The model, the rig (default: ``teleprim synth``'s) and the operator's axes, checked
    against each other: the simulated slave moves the rig's three axes."""
    from teleprim.learning.model import load_model
    from teleprim.sim.rig import Rig

    model = load_model(model_path)
    axes = tuple(a.strip() for a in operator_axes.split(",") if a.strip())
    if not axes:
        raise TeleprimError("--operator-axes must name at least one axis")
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
    return model, rig, axes


def _check_study_options(outdir: Path, subjects: int, trials: int, workers: int | None) -> None:
    if outdir.exists() and not outdir.is_dir():
        raise TeleprimError(f"{outdir}: exists and is not a directory")
    if subjects < 1 or trials < 1:
        raise TeleprimError("--subjects and --trials must be at least 1")
    if workers is not None and workers < 1:
        raise TeleprimError(f"--workers must be at least 1, not {workers}")


@app.command()
@click.argument("model_path", metavar="MODEL.json", type=click.Path(path_type=Path))
@click.option("--mode", type=click.Choice(["agent-sync", "human-sync", "autonomous", "human-only"]),
              default="agent-sync", show_default=True)
@click.option("--operator", "operator_spec", default=None,
              help="Operator: a recording to replay (CSV/NPZ) or 'reactive' (a simulated person).")
@click.option("--operator-axes", default="y", show_default=True, help="Axes the operator drives, e.g. y or x,y.")
@click.option("--speed", type=float, default=1.0, show_default=True, help="Replay speed factor.")
@click.option("--autonomous-after", type=float, default=None,
              help="Switch to full autonomy after this fraction of the run (0..1).")
@click.option("--rig", "rig_path", type=PATH, default=None,
              help="Rig file (JSON); default: the rig of teleprim synth.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the reactive operator.")
@click.option("-o", "--output", required=True, type=PATH, help="Run to write (CSV).")
@click.option("--metrics", "metrics_path", type=PATH, default=None, help="Also write the run's measures (JSON).")
def simulate(model_path, mode, operator_spec, operator_axes, speed, autonomous_after, rig_path, seed, output,
             metrics_path) -> None:
    """Simulate shared teleoperation with the MuJoCo slave and a simulated operator."""
    import json

    from teleprim import io as tio
    from teleprim.sim.operators import (
        ReactiveOperator,
        ReplayOperator,
        Subject,
        load_operator,
    )
    from teleprim.sim.session import run_session

    if not (np.isfinite(speed) and speed > 0):
        raise TeleprimError(f"--speed must be a positive number, not {speed}")
    if autonomous_after is not None and not (0.0 <= autonomous_after <= 1.0):
        raise TeleprimError(f"--autonomous-after must be a fraction in [0, 1], not {autonomous_after}")
    model, rig, axes = _simulation_inputs(model_path, rig_path, operator_axes)
    operator = None
    if mode != "autonomous":
        if operator_spec is None:
            raise TeleprimError(f"--mode {mode} needs --operator (a recording or 'reactive')")
        if operator_spec == "reactive":
            operator = ReactiveOperator(rig, model.names, Subject.draw(np.random.default_rng(seed)))
        else:
            rec = load_operator(operator_spec)
            if tuple(rec.names) != tuple(model.names):
                raise TeleprimError(f"{operator_spec}: columns {', '.join(rec.names)} differ from the model's "
                                    f"DOFs {', '.join(model.names)}")
            operator = ReplayOperator(rec, speed)
    result = run_session(model, mode, rig, operator, axes, autonomous_after=autonomous_after, seed=seed)
    header, cols = result.columns()
    outputs = [(output, tio.csv_text(header, cols))]
    if metrics_path is not None:
        outputs.append((metrics_path, json.dumps(tio.json_ready(result.metrics()), indent=2) + "\n"))
    tio.write_all(outputs)
    m = result.metrics()
    click.echo(f"{mode}: {m['execution_time']:.2f} s, holes {m['holes_inserted']}, collisions {m['collisions']}, "
               f"missed {m['missed_holes']} -> {output}", err=True)


class _TrialProgress:
    """A progress bar over trials on a terminal; silent otherwise."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty()
        self._bar = None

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
    """The study's per-mode summary as a Markdown table."""
    lines = [("| mode | execution time (s) mean [min, max] | collisions mean [min, max] | "
             "missed holes mean [min, max] | success |"), "|---|---|---|---|---|"]
    for mode in result.modes:
        sm = result.summary[mode]

        def cell(key: str, fmt: str, sm: dict = sm) -> str:
            v = sm[key]
            return f"{v['mean']:{fmt}} [{v['min']:{fmt}}, {v['max']:{fmt}}]"

        lines.append(f"| {mode} | {cell('execution_time', '.2f')} | {cell('collisions', '.2f')} | "
                     f"{cell('missed_holes', '.2f')} | {sm['success_rate']:.2f} |")
    return "\n".join(lines) + "\n"


@app.command()
@click.argument("model_path", metavar="MODEL.json", type=click.Path(path_type=Path))
@click.option("--subjects", type=int, default=8, show_default=True, help="Simulated subjects.")
@click.option("--trials", type=int, default=4, show_default=True, help="Trials per subject and mode.")
@click.option("--rig", "rig_path", type=PATH, default=None, help="Rig file (JSON); default: the rig of teleprim synth.")
@click.option("--operator-axes", default="y", show_default=True, help="The operator's axes in the shared modes.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--workers", type=int, default=None, help="Local processes (default: one per CPU).")
@click.option("-o", "--output", "outdir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder for study.json, study.md and the figures.")
def study(model_path, subjects, trials, rig_path, operator_axes, seed, workers, outdir) -> None:
    """A simulated user study: human-only, human-synchronized and agent-synchronized."""
    import json

    from teleprim import io as tio
    from teleprim.evaluation.study import run_study
    from teleprim.report.sharing_plots import clock_figure, study_figures

    _check_study_options(outdir, subjects, trials, workers)
    model, rig, axes = _simulation_inputs(model_path, rig_path, operator_axes)
    with _TrialProgress("trials") as progress:
        result = run_study(model, rig, subjects, trials, operator_axes=axes, seed=seed, workers=workers,
                           progress=progress)
    files = [(outdir / "study.json", json.dumps(tio.json_ready(result.to_json_dict()), indent=2) + "\n"),
             (outdir / "study.md", study_table(result))]
    files += [(outdir / name, png) for name, png in study_figures(result).items()]
    sessions = [result.sessions[m] for m in result.modes if m in result.sessions and m != "human-only"]
    if sessions:
        files.append((outdir / "study_clock.png", clock_figure(sessions, [r.mode for r in sessions])))
    tio.write_all(files)
    click.echo(study_table(result), nl=False)
    click.echo(f"{subjects} subjects x {trials} trials x {len(result.modes)} modes in {result.wall_time:.0f} s "
               f"-> {outdir}", err=True)


@app.command()
@click.option("-o", "--output", "outdir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("teleprim-demo"), show_default=True, help="Folder for report.html and the rest.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--subjects", type=int, default=4, show_default=True, help="Simulated subjects in the study.")
@click.option("--trials", type=int, default=2, show_default=True, help="Trials per subject and mode.")
@click.option("--workers", type=int, default=None, help="Processes for the study (default: one per CPU).")
def demo(outdir, seed, subjects, trials, workers) -> None:
    """The whole paper on synthetic data: learning, the Fig. 4 comparison, shared teleoperation
    (Fig. 9), a simulated study (Figs. 10-11), and OUTDIR/report.html."""
    from teleprim import io as tio
    from teleprim.evaluation.demo import demo_files, run_demo

    _check_study_options(outdir, subjects, trials, workers)
    with _StepProgress() as progress:
        result = run_demo(seed=seed, subjects=subjects, trials=trials, workers=workers, progress=progress)
        files = demo_files(result, outdir)
    tio.write_all(files)
    t = sum(result.timings.values())
    click.echo(f"wrote {outdir / 'report.html'}, metrics.json and {sum(str(p).endswith('.png') for p, _ in files)} "
               f"figures in {t:.0f} s", err=True)


class _StepProgress:
    """One progress bar per step of the main job, on a terminal; one line per step otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self._bar = None
        self._tasks: dict[str, int] = {}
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


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 success, 2 bad input)."""
    try:
        app.main(args=argv, prog_name="teleprim", standalone_mode=False)
    except TeleprimError as exc:
        click.echo(f"teleprim: error: {exc}", err=True)
        return 2
    except click.exceptions.Exit as exc:
        return int(exc.exit_code or 0)
    except click.ClickException as exc:
        # Click's usage errors span several lines; users get the one that matters.
        click.echo(f"teleprim: error: {' '.join(exc.format_message().split())}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("teleprim: aborted", err=True)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

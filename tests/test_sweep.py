"""Tests of ``teleprim sweep``: the grid, the table, both backends, resumption, bad files.

The cells are tiny (a model of 100 samples per demo and K = 10, sessions cut at 1 s of
simulated time) so that a sweep of a few cells takes seconds; what is tested is the sweep's
bookkeeping and wiring, not the quality of the runs.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.cli import main
from teleprim.data.demos import Demo
from teleprim.data.synth import synth_rig, synthesize
from teleprim.evaluation.backends import BACKENDS, get_backend
from teleprim.evaluation.sweep import cell_key, parse_sweep, run_sweep
from teleprim.learning.model import Primitive
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session

TINY = """
run = "simulate"
[data]
samples = 100
[simulate]
max_time = {max_time}
[grid]
components = 10
mode = ["agent-sync", "human-sync"]
speed = {speeds}
N = [1000, 2000]
"""


def write_sweep(directory: Path, max_time: float = 1.0, speeds: str = "[0.5, 2.0]", text: str | None = None) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "sweep.toml"
    path.write_text(text if text is not None else TINY.format(max_time=max_time, speeds=speeds))
    return path


def deterministic(table):
    """The table without its machine-dependent columns (each cell's wall and CPU time)."""
    return table.drop(["seconds", "cpu_seconds"])


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The tiny sweep on two local processes: (sweep file, output folder, result)."""
    d = tmp_path_factory.mktemp("sweep")
    path = write_sweep(d)
    result = run_sweep(parse_sweep(path), d / "out", workers=2)
    return path, d / "out", result


# --- the grid and the table ---------------------------------------------------------------
def test_grid_cells_and_table(local_run):
    _path, out, result = local_run
    # 2 speeds x (2 agent-sync clocks + 1 human-sync, whose clock settings do not apply).
    assert len(result.rows) == 6 and result.computed == 6 and result.reused == 0 and result.models_learned == 1
    t = pq.read_table(out / "results.parquet")
    assert t.num_rows == 6
    rows = t.to_pylist()
    assert [(r["mode"], r["speed"], r["N"]) for r in rows] == [
        ("agent-sync", 0.5, 1000), ("agent-sync", 0.5, 2000), ("agent-sync", 2.0, 1000), ("agent-sync", 2.0, 2000),
        ("human-sync", 0.5, None), ("human-sync", 2.0, None)]  # in GRID_KEYS order: mode, speed, N
    assert all(r["error"] is None for r in rows)
    assert {r["cell"] for r in rows} == {p.stem for p in (out / "cells").glob("*.json")}
    # The CSV holds the same table.
    csv = pacsv.read_csv(out / "results.csv")
    assert csv.column("cell").to_pylist() == t.column("cell").to_pylist()
    assert np.allclose(csv.column("execution_time").to_numpy(), t.column("execution_time").to_numpy())


def test_cells_are_the_library_runs(local_run):
    """A cell's measures are run_session's with the cell's settings (the sweep's wiring)."""
    _path, out, result = local_run
    row = next(r for r in result.rows if r["mode"] == "agent-sync" and r["speed"] == 2.0 and r["N"] == 2000)
    (model_file,) = (out / "models").glob("*.json")
    model = Primitive.from_dict(json.loads(json.loads(model_file.read_text())["model"]))
    op = synthesize(5, seed=0).demos[4]
    t = op.t - op.t[0]
    op = Demo(t=t * model.phase.duration / t[-1], X=op.X, names=op.names, source="op")
    m = run_session(model, "agent-sync", synth_rig(), ReplayOperator(op, 2.0), ("y",), max_time=1.0, seed=0,
                    agent_options={"estimator": "window", "lead": None,
                                   "window": 2000, "step": 2e-4, "increment": 1e-3}).metrics()
    assert row["execution_time"] == m["execution_time"]
    assert row["collisions"] == m["collisions"] and row["n_inserted"] == m["n_inserted"]
    assert row["clock_slope"] == m["clock"]["slope"]
    # One cycle over the replay: the recording stretched to the learned cycle, at 2x.
    assert row["slope_to_operator"] == pytest.approx(m["clock"]["slope"] / (2 * np.pi / (model.phase.duration / 2.0)))


def test_keys_follow_the_settings(tmp_path):
    a = parse_sweep(write_sweep(tmp_path / "a"))
    b = parse_sweep(write_sweep(tmp_path / "b", speeds="[2.0, 0.5, 1]"))
    ka, kb = {cell_key(c) for c in a.cells()}, {cell_key(c) for c in b.cells()}
    assert ka < kb and len(kb) == 9  # the same settings, the same key; a new speed, new keys
    c = parse_sweep(write_sweep(tmp_path / "c", max_time=1.5))
    assert not ka & {cell_key(x) for x in c.cells()}  # any setting changes every key


@settings(max_examples=20, deadline=None)
@given(speeds=st.lists(st.sampled_from([0.5, 1, 1.5, 2]), min_size=1, max_size=4, unique=True),
       windows=st.lists(st.sampled_from([500, 1000, 2000]), min_size=1, max_size=3, unique=True),
       modes=st.lists(st.sampled_from(["agent-sync", "human-sync", "autonomous", "human-only"]), min_size=1,
                      max_size=4, unique=True))
def test_grid_is_the_product_of_its_keys(tmp_path_factory, speeds, windows, modes):
    text = (f"[grid]\nspeed = {speeds}\nN = {windows}\nmode = {json.dumps(modes)}\n"
            f"operator_axes = [\"y\", \"x,y\"]\n")
    d = tmp_path_factory.mktemp("grid")
    cells = parse_sweep(write_sweep(d, text=text)).cells()
    # agent-sync: every key; human-sync: no clock; human-only: no axes; autonomous: no operator.
    per_mode = {"agent-sync": len(speeds) * len(windows) * 2, "human-sync": len(speeds) * 2,
                "human-only": len(speeds), "autonomous": 1}
    assert len(cells) == sum(per_mode[m] for m in modes)
    keys = [cell_key(c) for c in cells]
    assert len(set(keys)) == len(keys)
    # A number's spelling (1 or 1.0) and the order of the values do not change a cell's key.
    floats = "[" + ", ".join(f"{float(v)!r}" for v in speeds[::-1]) + "]"
    again = parse_sweep(write_sweep(d, text=text.replace(f"speed = {speeds}", f"speed = {floats}"))).cells()
    assert sorted(cell_key(c) for c in again) == sorted(keys)


def test_changed_grid_reuses_only_its_cells(local_run, tmp_path):
    _path, out, _ = local_run
    work = tmp_path / "out"
    shutil.copytree(out, work)
    before = {p.name: p.stat().st_ino for p in (work / "cells").glob("*.json")}
    grown = parse_sweep(write_sweep(tmp_path / "g", speeds="[0.5, 2.0, 1.0]"))
    res = run_sweep(grown, work, workers=1)
    assert (res.reused, res.computed, res.models_learned) == (6, 3, 0)
    assert {p.name: p.stat().st_ino for p in (work / "cells").glob("*.json") if p.name in before} == before
    # A changed setting of every cell: nothing reused, the old cells kept but not in the table.
    shrunk = parse_sweep(write_sweep(tmp_path / "s", max_time=0.5, speeds="[1.0]"))
    res = run_sweep(shrunk, work, workers=1)
    assert (res.reused, res.computed, res.stale) == (0, 3, 9)
    t = pq.read_table(work / "results.parquet")
    assert t.num_rows == 3 and set(t.column("max_time").to_pylist()) == {0.5}


def test_study_cells(tmp_path):
    text = """
run = "study"
[data]
samples = 100
[study]
subjects = 1
trials = 1
modes = ["agent-sync", "human-sync"]
max_time = 1.0
[grid]
components = 10
seed = [0, 1]
"""
    res = run_sweep(parse_sweep(write_sweep(tmp_path, text=text)), tmp_path / "out", workers=1)
    t = pq.read_table(tmp_path / "out" / "results.parquet")
    assert t.num_rows == 2 and "N" not in t.column_names
    for r in t.to_pylist():
        assert r["clock"] == "filter" and r["clock_settings"] is None  # run_study's default clock
        assert r["agent_sync_execution_time"] == pytest.approx(1.0)
        assert r["human_sync_execution_time"] == pytest.approx(1.0)
        assert 0 <= r["agent_sync_success_rate"] <= 1
    assert res.computed == 2


def test_clock_section_runs_the_clock_it_names_with_its_settings(tmp_path):
    """``[clock]``: a simulate sweep of the agent's default clock with a setting over it; the
    cells are run_session's with those options, and the table says which clock ran."""
    text = """
run = "simulate"
[data]
samples = 100
[simulate]
max_time = 1.0
[clock]
name = "filter"
settings = { lead = 0.05, filter_options = { evidence_weight = 0.5 } }
[grid]
components = 10
mode = ["agent-sync", "human-sync"]
speed = 2.0
"""
    path = write_sweep(tmp_path, text=text)
    sweep = parse_sweep(path)
    assert sweep.clock == {"name": "filter", "settings": {"lead": 0.05, "filter_options": {"evidence_weight": 0.5}}}
    res = run_sweep(sweep, tmp_path / "out", workers=1)
    rows = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    sync, hs = rows
    assert sync["clock"] == "filter" and json.loads(sync["clock_settings"]) == sweep.clock["settings"]
    assert sync["N"] is None and hs["clock"] is None and hs["clock_settings"] is None
    (model_file,) = (tmp_path / "out" / "models").glob("*.json")
    model = Primitive.from_dict(json.loads(json.loads(model_file.read_text())["model"]))
    op = synthesize(5, seed=0).demos[4]
    t = op.t - op.t[0]
    op = Demo(t=t * model.phase.duration / t[-1], X=op.X, names=op.names, source="op")
    opts = {"estimator": "filter", "lead": 0.05, "start_noise": 0.2, "filter_options": {"evidence_weight": 0.5}}
    m = run_session(model, "agent-sync", synth_rig(), ReplayOperator(op, 2.0), ("y",), max_time=1.0, seed=0,
                    agent_options=opts).metrics()
    assert sync["clock_slope"] == m["clock"]["slope"] and sync["execution_time"] == m["execution_time"]
    default = run_session(model, "agent-sync", synth_rig(), ReplayOperator(op, 2.0), ("y",), max_time=1.0, seed=0)
    assert default.metrics()["clock"]["slope"] != m["clock"]["slope"]  # the settings changed the run
    # Another clock setting is another cell: nothing reused.
    other = write_sweep(tmp_path / "b", text=text.replace("lead = 0.05", "lead = 0.1"))
    assert run_sweep(parse_sweep(other), tmp_path / "out", workers=1).reused == 1  # only human-sync's cell
    assert res.computed == 2


def test_model_files(local_run, tmp_path):
    """Cells on the user's model file and recording, keyed by their bytes."""
    import hashlib

    from teleprim import io as tio

    _, out, _ = local_run
    (model_file,) = (out / "models").glob("*.json")
    model = tmp_path / "model.json"
    model.write_text(json.loads(model_file.read_text())["model"])
    op = synthesize(5, seed=0).demos[4]
    tio.write_text(tmp_path / "op.csv", tio.csv_text(["t", *op.names], [op.t, *op.X.T]))
    text = """
[data]
source = "files"
models = ["model.json"]
[operator]
recording = "op.csv"
[simulate]
max_time = 0.5
[grid]
mode = ["autonomous", "agent-sync"]
N = 1000
"""
    path = write_sweep(tmp_path, text=text)
    res = run_sweep(parse_sweep(path), tmp_path / "out", workers=1)
    rows = res.rows
    assert [r["mode"] for r in rows] == ["autonomous", "agent-sync"] and all(r["error"] is None for r in rows)
    assert rows[0]["operator"] is None and rows[1]["recording"] == "op.csv"
    assert rows[1]["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    # A changed model file is a new cell, never the old result.
    model.write_text(model.read_text() + "\n")
    res = run_sweep(parse_sweep(path), tmp_path / "out", workers=1)
    assert (res.reused, res.computed) == (0, 2)


def test_example_sweep_file():
    example = Path(__file__).resolve().parent.parent / "examples" / "sweep.toml"
    sweep = parse_sweep(example)
    cells = sweep.cells()
    assert len(cells) == 3 * 3 * 3 * 2 * 2  # data sets x speeds x axes x N x sigma_s, as its comment says
    assert {c["operator_axes"] for c in cells} == {"y", "x,y", "y,z"} and {c["sigma_s"] for c in cells} == {None, 0.05}


def test_backend_registry():
    assert set(BACKENDS) == {"processes", "ray"}
    with pytest.raises(Exception, match="backend must be one of processes, ray"):
        get_backend("dask")


# --- the same table from both backends -------------------------------------------------------
def test_ray_gives_the_same_table(local_run, tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'teleprim[ray]')")
    path, out, _ = local_run
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_sweep(parse_sweep(path), tmp_path / "ray", backend="ray")
    finally:
        ray.shutdown()
    assert res.computed == 6 and res.models_learned == 1
    local = pq.read_table(out / "results.parquet")
    remote = pq.read_table(tmp_path / "ray" / "results.parquet")
    assert deterministic(local).equals(deterministic(remote))
    # The same model was learned on both (its training record also holds the fit's wall time).
    (a,), (b,) = (out / "models").glob("*.json"), (tmp_path / "ray" / "models").glob("*.json")
    ma, mb = (json.loads(json.loads(f.read_text())["model"]) for f in (a, b))
    assert (ma["gmm"], ma["dmp"]) == (mb["gmm"], mb["dmp"])


def test_one_process_gives_the_same_table(local_run, tmp_path):
    path, out, _ = local_run
    run_sweep(parse_sweep(path), tmp_path / "one", workers=1)
    assert deterministic(pq.read_table(out / "results.parquet")).equals(
        deterministic(pq.read_table(tmp_path / "one" / "results.parquet")))


# --- resumption after a killed run -----------------------------------------------------------
def _console() -> list[str]:
    here = Path(sys.executable).parent / "teleprim"
    return [str(here)] if here.is_file() else [sys.executable, "-m", "teleprim"]


def _start_and_kill(path: Path, out: Path, signum: int, at_least: int) -> subprocess.Popen:
    proc = subprocess.Popen([*_console(), "sweep", str(path), "-o", str(out), "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while len(list((out / "cells").glob("*.json"))) < at_least:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the sweep did not finish a cell in 120 s"
        time.sleep(0.05)
    os.kill(proc.pid, signum)
    proc.wait(timeout=60)
    return proc


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM])
def test_killed_sweep_resumes(tmp_path, signum):
    path = write_sweep(tmp_path, max_time=0.5, speeds="[0.5, 1.0, 2.0]")  # 9 cells of under a second each
    out = tmp_path / "out"
    proc = _start_and_kill(path, out, signum, at_least=2)
    assert proc.returncode == -signum if signum == signal.SIGKILL else 143
    if signum == signal.SIGTERM:
        (line,) = proc.stderr.read().splitlines()
        assert line.startswith("teleprim: interrupted by SIGTERM; ") and "finished cells are kept" in line, line
    kept = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "cells").glob("*.json")}
    assert 2 <= len(kept) < 9
    assert not (out / "results.parquet").exists()
    assert not [p for p in (out / "cells").iterdir() if p.suffix != ".json"]  # no half-written cell
    res = run_sweep(parse_sweep(path), out, workers=1)
    assert (res.reused, res.computed) == (len(kept), 9 - len(kept))
    # The finished cells were not computed again: the very same files.
    now = {n: ((out / "cells" / n).stat().st_ino, (out / "cells" / n).stat().st_mtime_ns) for n in kept}
    assert now == kept
    assert pq.read_table(out / "results.parquet").num_rows == 9


# --- bad sweep files --------------------------------------------------------------------------
BAD = [
    ("[grid]\nspeeed = [1.0]\n", "grid has an unknown key \"speeed\""),
    ("[grid]\nspeed = [0.0]\n", "grid.speed[0] must be a number in [0.05, 20]"),
    ("[grid]\nN = [1000.5]\n", "grid.N[0] must be an integer"),
    ("[grid]\nN = \"many\"\n", "grid.N[0] must be an integer"),
    ("[grid]\nN = []\n", "grid.N must be a list of 1 to 1000 values"),
    ("[grid]\nN = [100000]\n", "must span less than half a cycle"),
    ("[grid]\noperator_axes = [\"y,y\"]\n", "grid.operator_axes repeats an axis"),
    ("[grid]\noperator_axes = [\"w\"]\n", "grid.operator_axes: w not among the model's DOFs"),
    ("[grid]\nspeed = [1, 1.0]\n", "grid.speed repeats a value"),
    ("run = \"study\"\n[grid]\nN = [1000]\n", "grid.N applies to run = \"simulate\""),
    ("run = \"optimise\"\n", "run must be one of \"simulate\", \"study\""),
    ("[data]\nsource = \"files\"\n", "data.models is needed"),
    ("[data]\nmodels = [\"m.json\"]\n", "data.models applies to data.source = \"files\""),
    ("[operator]\nkind = \"reactive\"\n[grid]\nspeed = [2.0]\n", "grid.speed applies to operator.kind = \"replay\""),
    ("[simulate]\nmax_time = -1\n", "simulate.max_time must be a positive number"),
    ("[grid\nN = [1]\n", "not a valid TOML file"),
    ("[grid]\nN = [123456789012345678901234567890]\n", "grid.N[0] must be an integer in [1, 100000]"),
    ("[grid]\nseed = [-1]\n", "grid.seed[0] must be an integer in [0, 4294967295]"),
    ("[data]\n[data.extra]\nx = 1\n", "data has an unknown key \"extra\""),
    ("x = \"\u00e9\"\n# " + "pad " * 300_000, "more than the 1048576-byte limit for a sweep file"),
    ("[data]\nsource = \"files\"\nmodels = [\"missing.json\"]\n[operator]\nkind = \"reactive\"\n",
     "missing.json: no such file"),
    ("[data]\nsource = \"files\"\nmodels = [\"missing.json\"]\n", "operator.recording is needed"),
    ("[clock]\nname = \"kalman\"\n", "clock.name must be one of \"filter\", \"window\""),
    ("[clock]\nname = \"filter\"\n[grid]\nN = [1000]\n", "grid.N is Table 1's window's"),
    ("[clock]\nsettings = { leed = 0.1 }\n", "clock.settings is refused: unknown clock setting 'leed'"),
    ("[clock]\nsettings = { filter_options = { bin = 8 } }\n", "unknown filter option 'bin'"),
    ("[clock]\nsettings = { window = 1000 }\n", "clock.settings sets window: with the window clock"),
    ("[clock]\ncolour = 1\n", "clock has an unknown key \"colour\""),
]


@pytest.mark.parametrize(("text", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_sweep_file(tmp_path, capsys, text, message):
    path = write_sweep(tmp_path, text=text)
    out = tmp_path / "out"
    capsys.readouterr()
    rc = main(["sweep", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert str(path if "no such file" not in message else tmp_path / "missing.json") in lines[0]
    assert not out.exists()


def test_bad_options(tmp_path, capsys):
    path = write_sweep(tmp_path)
    assert main(["sweep", str(path), "-o", str(tmp_path / "out"), "--workers", "0"]) == 2
    assert "--workers must be in [1, 64]" in capsys.readouterr().err
    assert main(["sweep", str(path), "-o", str(path)]) == 2  # the output folder is the sweep file
    capsys.readouterr()
    # Nobody listens on port 1: refused at once (Ray itself would retry for minutes).
    assert main(["sweep", str(path), "-o", str(tmp_path / "out"), "--ray", "127.0.0.1:1"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "--ray 127.0.0.1:1: cannot connect" in line or "--ray needs Ray" in line
    assert not (tmp_path / "out").exists()


def test_the_sweep_files_choices_are_the_librarys_registries():
    """Modes, operators and study modes come from the loop's, the simulator's and the study's
    own names (read when first needed), so a registered mode or operator is a sweep choice."""
    from teleprim import schema as S
    from teleprim.evaluation.study import STUDY_MODES
    from teleprim.evaluation.sweep import GRID_KEYS, SWEEP_SCHEMA
    from teleprim.names import LazyNames
    from teleprim.sharing.loop import MODES
    from teleprim.sim.registry import OPERATORS

    assert tuple(GRID_KEYS["mode"][0].choices) == tuple(MODES)
    operator = SWEEP_SCHEMA.fields["operator"].spec.fields["kind"].spec
    assert tuple(operator.choices) == tuple(OPERATORS)
    modes = SWEEP_SCHEMA.fields["study"].spec.fields["modes"].spec.item
    assert tuple(modes.choices) == STUDY_MODES
    assert "agent-sync" in GRID_KEYS["mode"][0].choices and "teleop" not in GRID_KEYS["mode"][0].choices
    lazy = LazyNames("teleprim.sim.registry", "OPERATORS")
    assert S.String(choices=lazy).ok("reactive") and not S.String(choices=lazy).ok("puppet")

"""Hostile tests of what the commands write (issue 15, part A).

The contract: no output ever destroys an input, another output or a special file; multi-file
outputs appear whole or not at all; SIGINT/SIGTERM at any moment leave no partial output and
no temporary file (exit 130/143, one line); numeric trouble and bad options give one line on
stderr and exit 2, never a traceback or a dependency's warning.

Most probes call :func:`teleprim.cli.main` in-process; the interrupt tests run the console
script in subprocesses and send real signals.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim import io as tio
from teleprim.cli import main
from teleprim.data.synth import synthesize, write_dataset
from teleprim.errors import TeleprimError

FAST = ["--samples", "300", "--components", "30"]


# --- helpers ---------------------------------------------------------------------------------


def run(capsys, *args) -> tuple[int, str, str]:
    """``main(args)``: its status, stdout and stderr; an escaping exception fails the test."""
    capsys.readouterr()
    argv = [str(a) for a in args]
    try:
        rc = main(argv)
    except BaseException as exc:  # noqa: BLE001 - anything escaping main breaks the contract
        pytest.fail(f"teleprim {' '.join(argv)}: main() raised {type(exc).__name__}: {exc}")
    out, err = capsys.readouterr()
    return rc, out, err


def snapshot(root: Path) -> dict[str, str]:
    """Every entry under ``root``: relative path -> content hash (or its kind)."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            st_ = os.lstat(p)
            if stat.S_ISLNK(st_.st_mode):
                found[rel] = "link->" + os.readlink(p)
            elif stat.S_ISREG(st_.st_mode):
                found[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            elif stat.S_ISDIR(st_.st_mode):
                found[rel] = "dir"
            else:
                found[rel] = "special"
    return found


def temporaries(root: Path) -> list[str]:
    return [str(p) for p in root.rglob(".*.tmp")]


def assert_refused(rc: int, err: str, *names: str) -> None:
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("teleprim: error: ")
    for name in names:
        assert name in lines[0], (name, err)


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> dict[str, Path]:
    """A synthetic dataset, a model learned from it, a rig and an operator recording."""
    root = tmp_path_factory.mktemp("hostile")
    data = synthesize(n_demos=3, seed=3)
    write_dataset(data, root / "data")
    model = teleprim.learn(teleprim.load_demos([root / "data" / f"demo_{i:02d}.csv" for i in range(2)]),
                           n_samples=300, components=30)
    model.save(root / "model.json")
    shutil.copy(root / "data" / "demo_02.csv", root / "op.csv")
    return {"root": root, "demos": [root / "data" / f"demo_{i:02d}.csv" for i in range(2)],
            "model": root / "model.json", "rig": root / "data" / "rig.json", "op": root / "op.csv",
            "truth": root / "data"}


@pytest.fixture
def ws(workspace, tmp_path) -> dict[str, Path]:
    """A private copy of the workspace (tests may plant links and special files in it)."""
    root = tmp_path / "ws"
    shutil.copytree(workspace["root"], root, symlinks=True)
    return {k: ([root / p.relative_to(workspace["root"]) for p in v] if isinstance(v, list)
                else root / v.relative_to(workspace["root"])) for k, v in workspace.items()}


# --- 1. no input is ever overwritten ---------------------------------------------------------

# (name, argv builder, paths the message must name). Paths are relative to the workspace copy;
# every command is refused before it reads anything, so nothing changes.
COLLISIONS = [
    ("learn -o demo", lambda w: ["learn", *w["demos"], "-o", w["demos"][0]], ["demo_00.csv"]),
    ("learn -o ./x/../demo", lambda w: ["learn", *w["demos"], "-o", w["root"] / "data" / "nope" / ".." / "demo_01.csv"],
     ["demo_01.csv"]),
    ("learn --phases demo", lambda w: ["learn", *w["demos"], "-o", w["root"] / "m2.json", "--phases", w["demos"][1]],
     ["demo_01.csv"]),
    ("learn -o X --phases X", lambda w: ["learn", *w["demos"], "-o", w["root"] / "m2.json",
                                         "--phases", w["root"] / "m2.json"], ["m2.json"]),
    ("learn -o link-to-demo", lambda w: ["learn", *w["demos"], "-o", w["root"] / "link.csv"], ["link.csv", "demo_00"]),
    ("learn -o hardlink-to-demo", lambda w: ["learn", *w["demos"], "-o", w["root"] / "hard.csv"],
     ["hard.csv", "demo_00"]),
    ("reproduce -o model", lambda w: ["reproduce", w["model"], "-o", w["model"]], ["model.json"]),
    ("reproduce -o link-to-model", lambda w: ["reproduce", w["model"], "-o", w["root"] / "mlink.json"],
     ["mlink.json", "model.json"]),
    ("simulate -o model", lambda w: ["simulate", w["model"], "--mode", "autonomous", "-o", w["model"]], ["model.json"]),
    ("simulate -o operator", lambda w: ["simulate", w["model"], "--operator", w["op"], "-o", w["op"]], ["op.csv"]),
    ("simulate --metrics model", lambda w: ["simulate", w["model"], "--mode", "autonomous", "-o", w["root"] / "r.csv",
                                            "--metrics", w["model"]], ["model.json"]),
    ("simulate --rig R -o R", lambda w: ["simulate", w["model"], "--mode", "autonomous", "--rig", w["rig"],
                                         "-o", w["rig"]], ["rig.json"]),
    ("simulate -o X --metrics X", lambda w: ["simulate", w["model"], "--mode", "autonomous", "-o", w["root"] / "r.csv",
                                             "--metrics", w["root"] / "r.csv"], ["r.csv"]),
    ("simulate --metrics ../operator", lambda w: ["simulate", w["model"], "--operator", w["op"], "-o",
                                                  w["root"] / "r.csv",
                                                  "--metrics", w["root"] / "data" / ".." / "op.csv"],
     ["op.csv"]),
    ("compare -o demo", lambda w: ["compare", *w["demos"], "-o", w["demos"][0]], ["demo_00.csv"]),
    ("compare -o rig", lambda w: ["compare", *w["demos"], "--rig", w["rig"], "-o", w["rig"]], ["rig.json"]),
    ("study -o model", lambda w: ["study", w["model"], "-o", w["model"]], ["model.json"]),
    ("demo -o a file", lambda w: ["demo", "-o", w["model"]], ["model.json"]),
    ("synth into a file", lambda w: ["synth", w["model"]], ["model.json"]),
]


@pytest.mark.parametrize("name, argv, names", COLLISIONS, ids=[c[0] for c in COLLISIONS])
def test_an_output_on_an_input_is_refused(capsys, ws, name, argv, names):
    os.symlink(ws["demos"][0], ws["root"] / "link.csv")
    os.link(ws["demos"][0], ws["root"] / "hard.csv")
    os.symlink(ws["model"], ws["root"] / "mlink.json")
    before = snapshot(ws["root"])
    rc, _out, err = run(capsys, *argv(ws))
    assert_refused(rc, err, *names)
    assert snapshot(ws["root"]) == before


SPECIAL = ["fifo", "directory", "link-to-fifo", "link-to-other-file", "dangling-link", "under-a-file"]


def plant(kind: str, path: Path, other: Path) -> Path:
    """Put a hostile entry of ``kind`` at ``path``; return the path to give as an output."""
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    elif kind == "link-to-fifo":
        os.mkfifo(path.with_name(path.name + ".fifo"))
        os.symlink(path.with_name(path.name + ".fifo"), path)
    elif kind == "link-to-other-file":
        other.write_text("a user's unrelated file\n")
        os.symlink(other, path)
    elif kind == "dangling-link":
        os.symlink(path.with_name("missing-target"), path)
    elif kind == "under-a-file":
        path.write_text("a file\n")
        return path / "out.csv"
    return path


@pytest.mark.parametrize("kind", SPECIAL)
@pytest.mark.parametrize("command", ["learn -o", "learn --phases", "reproduce", "simulate -o", "simulate --metrics"])
def test_an_output_on_a_special_file_is_refused(capsys, ws, kind, command):
    target = plant(kind, ws["root"] / "target", ws["root"] / "other.txt")
    free = ws["root"] / "free.out"
    argv = {
        "learn -o": ["learn", *ws["demos"], *FAST, "-o", target],
        "learn --phases": ["learn", *ws["demos"], *FAST, "-o", free, "--phases", target],
        "reproduce": ["reproduce", ws["model"], "-o", target],
        "simulate -o": ["simulate", ws["model"], "--mode", "autonomous", "-o", target],
        "simulate --metrics": ["simulate", ws["model"], "--mode", "autonomous", "-o", free, "--metrics", target],
    }[command]
    before = snapshot(ws["root"])
    rc, _out, err = run(capsys, *argv)
    assert_refused(rc, err, "target")
    assert snapshot(ws["root"]) == before


def test_dev_null_is_never_replaced(capsys, ws):
    st_before = os.stat("/dev/null")
    rc, _out, err = run(capsys, "reproduce", ws["model"], "-o", "/dev/null")
    assert_refused(rc, err, "/dev/null", "not a regular file")
    st_after = os.lstat("/dev/null")
    assert stat.S_ISCHR(st_after.st_mode) and st_after.st_ino == st_before.st_ino


@pytest.mark.parametrize("command", ["compare", "study", "demo", "synth"])
@pytest.mark.parametrize("kind", ["fifo", "dangling-link", "under-a-file"])
def test_an_output_folder_on_a_special_file_is_refused(capsys, ws, command, kind):
    target = plant(kind, ws["root"] / "target", ws["root"] / "other.txt")
    argv = {"compare": ["compare", *ws["demos"], "-o", target], "study": ["study", ws["model"], "-o", target],
            "demo": ["demo", "-o", target], "synth": ["synth", target]}[command]
    before = snapshot(ws["root"])
    rc, _out, err = run(capsys, *argv)
    assert_refused(rc, err, "target")
    assert snapshot(ws["root"]) == before


def test_a_folder_file_that_is_special_is_refused_at_commit(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    os.mkfifo(out / "b.txt")
    before = snapshot(tmp_path)
    with pytest.raises(TeleprimError, match="b.txt"):
        tio.write_folder(out, [(out / "a.txt", "A"), (out / "b.txt", "B")])
    assert snapshot(tmp_path) == before


def test_a_folder_file_that_is_an_input_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("an input\n")
    before = snapshot(tmp_path)
    with pytest.raises(TeleprimError, match="is the input"):
        tio.write_folder(out, [(out / "a.txt", "A")], inputs=[tmp_path / "out" / ".." / "out" / "a.txt"])
    assert snapshot(tmp_path) == before


# --- 2. multi-file outputs all-or-nothing ----------------------------------------------------


def test_synth_refuses_a_folder_with_a_dataset_unless_told(capsys, tmp_path):
    rc, _, err = run(capsys, "synth", tmp_path / "d", "--demos", "3")
    assert rc == 0, err
    (tmp_path / "d" / "notes.txt").write_text("the user's notes\n")
    before = snapshot(tmp_path)
    rc, _, err = run(capsys, "synth", tmp_path / "d", "--demos", "2", "--seed", "5")
    assert_refused(rc, err, "--overwrite", str(tmp_path / "d"))
    assert snapshot(tmp_path) == before
    rc, _, err = run(capsys, "synth", tmp_path / "d", "--demos", "2", "--seed", "5", "--overwrite")
    assert rc == 0, err
    names = sorted(str(p.relative_to(tmp_path / "d")) for p in (tmp_path / "d").rglob("*"))
    # One dataset: the third demo of the old one is gone, the user's file is kept.
    assert names == ["demo_00.csv", "demo_01.csv", "notes.txt", "rig.json", "truth", "truth/README.txt",
                     "truth/nominal.csv", "truth/progress_00.csv", "truth/progress_01.csv"]
    assert (tmp_path / "d" / "notes.txt").read_text() == "the user's notes\n"
    assert teleprim.load_demo(tmp_path / "d" / "demo_00.csv").t.size > 100
    assert temporaries(tmp_path) == []


def test_synth_on_a_full_disk_leaves_nothing(capsys, tmp_path, monkeypatch):
    """A tmpfs of 64 KiB where we may mount one (root), else a writer that runs out of space
    after two files."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)],
                             capture_output=True, check=False).returncode == 0
    if not mounted:
        real, calls = tio._write_fd, []

        def full(fd, tmp, data, path):
            calls.append(path)
            if len(calls) > 2:
                os.close(fd)
                raise TeleprimError(f"{path}: cannot write ({os.strerror(errno.ENOSPC)})")
            return real(fd, tmp, data, path)

        monkeypatch.setattr(tio, "_write_fd", full)
    try:
        (disk / "old").mkdir()
        (disk / "old" / "notes.txt").write_text("keep\n")
        before = snapshot(disk)
        for target in (disk / "new", disk / "old", disk / "a" / "b"):
            rc, _, err = run(capsys, "synth", target, "--demos", "6")
            assert_refused(rc, err, "No space left on device")
            assert snapshot(disk) == before
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)], check=True)


class _FailAt:
    """``os.replace`` that fails on its ``n``-th call (counting from 0) inside a commit."""

    def __init__(self, n: int) -> None:
        self.n, self.calls, self.real = n, 0, os.replace

    def __call__(self, src, dst, *args, **kwargs):
        if self.calls == self.n:
            self.calls += 1
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(dst))
        self.calls += 1
        return self.real(src, dst, *args, **kwargs)


@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(old=st.dictionaries(st.sampled_from(["a.txt", "b.txt", "sub/c.txt", "sub/d.txt", "keep.txt"]),
                           st.binary(max_size=20), max_size=5),
       new=st.dictionaries(st.sampled_from(["a.txt", "b.txt", "sub/c.txt", "sub/e.txt", "f/g.txt"]),
                           st.binary(max_size=20), min_size=1, max_size=5),
       fail_at=st.integers(-1, 6))
def test_write_folder_is_all_or_nothing(tmp_path_factory, old, new, fail_at):
    """Whatever the folder held and wherever a rename fails, the folder ends either exactly as
    before or with every new file and every other old file; never a temporary file."""
    root = tmp_path_factory.mktemp("fold")
    out = root / "out"
    if old:
        for rel, data in old.items():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            (out / rel).write_bytes(data)
    before = snapshot(root)
    fail = _FailAt(fail_at)
    mp = pytest.MonkeyPatch()
    try:
        if fail_at >= 0:
            mp.setattr(os, "replace", fail)
            mp.setattr(os, "rename", fail)
        try:
            tio.write_folder(out, [(out / rel, data) for rel, data in new.items()])
            ok = True
        except TeleprimError:
            ok = False
    finally:
        mp.undo()
    assert temporaries(root) == []
    if not ok:
        assert snapshot(root) == before
    else:
        expected = {**old, **new}
        found = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
        assert found == expected


@pytest.mark.parametrize("fail_at", [0, 1])
def test_write_all_rolls_back(tmp_path, monkeypatch, fail_at):
    (tmp_path / "m.json").write_text("old model\n")
    monkeypatch.setattr(os, "replace", _FailAt(fail_at))
    with pytest.raises(TeleprimError, match="nothing was changed"):
        tio.write_all([(tmp_path / "m.json", "new model\n"), (tmp_path / "p.csv", "phases\n")])
    monkeypatch.undo()
    assert (tmp_path / "m.json").read_text() == "old model\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_compare_keeps_the_users_files_and_replaces_its_own(capsys, ws):
    out = ws["root"] / "cmp"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    (out / "metrics.md").write_text("an old table\n")
    rc, _, err = run(capsys, "compare", *ws["demos"], "--components", "20", "-q", "-o", out)
    assert rc == 0, err
    assert (out / "notes.txt").read_text() == "mine\n"
    assert (out / "metrics.md").read_text() != "an old table\n"
    assert json.loads((out / "metrics.json").read_text())["em"]
    assert temporaries(ws["root"]) == []


# --- 3. interrupts ---------------------------------------------------------------------------


def test_an_interrupt_while_staging_leaves_nothing(capsys, ws, monkeypatch):
    """SIGTERM while the temporary files are written: exit 143, one line, old output intact."""
    out = ws["root"] / "traj.csv"
    out.write_text("previous\n")
    real = tio._write_fd

    def interrupted(*args):
        os.kill(os.getpid(), signal.SIGTERM)
        return real(*args)

    monkeypatch.setattr(tio, "_write_fd", interrupted)
    rc, _, err = run(capsys, "reproduce", ws["model"], "-o", out)
    assert rc == 143, err
    assert err.strip().splitlines() == ["teleprim: interrupted by SIGTERM; no output was written"]
    assert out.read_text() == "previous\n"
    assert temporaries(ws["root"]) == []


def test_an_interrupt_during_the_renames_lets_them_finish(capsys, ws, monkeypatch):
    """SIGINT between the two renames of a two-file output: both files are new, exit 0."""
    model, phases = ws["root"] / "m.json", ws["root"] / "p.csv"
    model.write_text("previous\n")
    real = os.replace

    def replace(src, dst, *a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        return real(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", replace)
    rc, _, err = run(capsys, "learn", *ws["demos"], *FAST, "-q", "-o", model, "--phases", phases)
    monkeypatch.undo()
    assert rc == 0, err
    assert "interrupted" not in err and "aborted" not in err
    assert teleprim.load_model(model).n_dofs == 3
    assert phases.read_text().startswith("demo,t,phase,reference")
    assert temporaries(ws["root"]) == []


def _console() -> list[str]:
    found = shutil.which("teleprim", path=os.path.dirname(sys.executable))
    return [found] if found else [sys.executable, "-m", "teleprim.cli"]


def _children(pid: int) -> set[int]:
    """Descendants of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            kids.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _interrupt(argv: list[str], delay: float, signum: int, cwd: Path, after_children: int = 0
               ) -> tuple[int, str, set[int]]:
    """Run the console script, send ``signum`` ``delay`` s after it started (or after it has
    ``after_children`` child processes); its status, stderr and children at that moment."""
    proc = subprocess.Popen([*_console(), *map(str, argv)], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while (after_children and len(_children(proc.pid)) < after_children and proc.poll() is None
           and time.monotonic() < deadline):
        time.sleep(0.05)
    time.sleep(delay)
    kids = _children(proc.pid)
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:  # pragma: no cover - a hang breaks the contract
        proc.kill()
        pytest.fail(f"{argv}: still running 120 s after {signal.Signals(signum).name}")
    return proc.returncode, err, kids


def _check_interrupted(rc: int, err: str, signum: int) -> None:
    assert rc in (0, 128 + signum), (rc, err)
    assert "Traceback" not in err, err
    if rc == 128 + signum:
        assert err.strip().splitlines()[-1:] == [
            f"teleprim: interrupted by {signal.Signals(signum).name}; no output was written"], err
        assert len(err.strip().splitlines()) <= 2, err  # at most the progress line before it


# From 0.5 s: before that the interpreter itself may still be starting (no handler can exist yet).
DELAYS = [0.5, 1.0, 1.5, 2.5, 4.0]


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_synth_loses_nothing(tmp_path, signum):
    """A real signal at several moments: either the whole new dataset or the old one."""
    outcomes = []
    for delay in DELAYS:
        work = tmp_path / f"d{delay}"
        work.mkdir()
        rc, err, _ = _interrupt(["synth", "out", "--demos", "60"], delay, signum, work)
        _check_interrupted(rc, err, signum)
        assert temporaries(work) == [], (delay, temporaries(work))
        files = sorted(str(p.relative_to(work)) for p in work.rglob("*"))
        if rc == 0:
            assert len([f for f in files if f.startswith("out/demo_")]) == 60, files
            assert (work / "out" / "rig.json").is_file()
        else:
            assert files == [], (delay, rc, err, files)
        outcomes.append(rc)
    assert any(rc != 0 for rc in outcomes), outcomes  # some signal did arrive mid-way


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_learn_keeps_the_previous_model(workspace, tmp_path, signum):
    demos = [str(p) for p in workspace["demos"]]
    outcomes = []
    for delay in DELAYS:
        work = tmp_path / f"l{delay}"
        work.mkdir()
        (work / "m.json").write_text("previous\n")
        rc, err, _ = _interrupt(["learn", *demos, *FAST, "-q", "-o", "m.json", "--phases", "p.csv"], delay,
                                signum, work)
        _check_interrupted(rc, err, signum)
        assert temporaries(work) == []
        if rc == 0:
            assert teleprim.load_model(work / "m.json").n_dofs == 3
            assert (work / "p.csv").is_file()
        else:
            assert (work / "m.json").read_text() == "previous\n"
            assert not (work / "p.csv").exists()
        outcomes.append(rc)
    assert any(rc != 0 for rc in outcomes), outcomes


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_interrupted_study_ends_its_workers(workspace, tmp_path, signum):
    """``study --workers 2``: after the signal no worker process survives, no output appears."""
    pools = 0
    for delay in (0.1, 1.0):  # once the two workers exist
        work = tmp_path / f"s{delay}"
        work.mkdir()
        rc, err, kids = _interrupt(["study", workspace["model"], "--rig", workspace["rig"], "--subjects", "2",
                                    "--trials", "1", "--workers", "2", "-o", "out"], delay, signum, work,
                                   after_children=2)
        _check_interrupted(rc, err, signum)
        deadline = time.monotonic() + 10
        while any(_alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [k for k in kids if _alive(k)], (delay, kids)
        assert temporaries(work) == []
        if rc != 0:
            assert not (work / "out").exists()
        pools += len(kids) >= 2
    assert pools, "the signal never reached a running pool: lengthen the delays"


# --- 4. the numeric guard --------------------------------------------------------------------


def _huge_demos(directory: Path, scale: float) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(2):
        t = np.linspace(0.0, 2.0 + 0.3 * i, 200)
        X = scale * np.column_stack([np.sin(2 * np.pi * t / t[-1]), np.cos(2 * np.pi * t / t[-1])])
        p = directory / f"h{i}.csv"
        p.write_text("t,a,b\n" + "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, (b, c) in zip(t, X)))
        paths.append(p)
    return paths


@pytest.mark.parametrize("scale", [1e150, 1e200, 1e306])
def test_huge_values_give_one_line(capsys, tmp_path, scale):
    demos = _huge_demos(tmp_path / "in", scale)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning escaping the guard fails the test
        rc, _out, err = run(capsys, "learn", *demos, "--samples", "100", "--components", "5", "-q",
                           "-o", tmp_path / "m.json")
    assert rc in (0, 2), err
    assert "Traceback" not in err and "Warning" not in err
    if rc == 2:
        assert len(err.strip().splitlines()) == 1 and "h0.csv" in err, err
        assert not (tmp_path / "m.json").exists()


def test_reproduce_from_a_huge_start_gives_one_line(capsys, ws):
    rc, _out, err = run(capsys, "reproduce", ws["model"], "--start", "1e308,0,0", "-o", ws["root"] / "t.csv")
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "model.json" in err, err
    assert not (ws["root"] / "t.csv").exists()


def _raise_in_reproduce(monkeypatch, action):
    from teleprim.learning.model import Primitive

    def reproduce(self, *a, **k):
        return action()

    monkeypatch.setattr(Primitive, "reproduce", reproduce)


@pytest.mark.parametrize("action, text", [
    (lambda: np.exp(np.array([1e4])), "overflow"),
    (lambda: np.log(np.zeros(1)), "divide"),
    (lambda: np.sqrt(-np.ones(1)), "invalid"),
    (lambda: float(10**400), "too large"),
    (lambda: warnings.warn("a numeric problem", RuntimeWarning, stacklevel=1), "a numeric problem"),
    (lambda: (_ for _ in ()).throw(MemoryError()), "memory"),
    (lambda: (_ for _ in ()).throw(RecursionError("deep")), "nested"),
    (lambda: Path("/nonexistent/teleprim/file").read_bytes(), "No such file"),
], ids=["exp-overflow", "log0", "sqrt-neg", "int-to-float", "RuntimeWarning", "MemoryError", "RecursionError",
        "OSError"])
def test_the_guard_turns_numeric_errors_into_one_line(capsys, ws, monkeypatch, action, text):
    _raise_in_reproduce(monkeypatch, action)
    rc, _out, err = run(capsys, "reproduce", ws["model"], "-o", ws["root"] / "t.csv")
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and text in lines[0], err
    if text not in ("No such file",):
        assert "model.json" in lines[0]
    assert not (ws["root"] / "t.csv").exists()


def test_other_warnings_do_not_reach_stderr(capsys, ws, monkeypatch):
    from teleprim.learning.model import Primitive

    real = Primitive.reproduce

    def reproduce(self, *a, **k):
        warnings.warn("a dependency's deprecation", DeprecationWarning, stacklevel=1)
        warnings.warn("a dependency's remark", UserWarning, stacklevel=1)
        return real(self, *a, **k)

    monkeypatch.setattr(Primitive, "reproduce", reproduce)
    rc, _out, err = run(capsys, "reproduce", ws["model"], "-o", ws["root"] / "t.csv")
    assert rc == 0, err
    assert err == ""
    assert (ws["root"] / "t.csv").read_text().startswith("t,s,x,y,z")


def test_the_guard_is_lifted_after_the_command(capsys, ws):
    """In-process callers get their numpy error state, warning filters and handlers back."""
    before = (np.geterr(), list(warnings.filters), signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    rc, _, err = run(capsys, "reproduce", ws["model"], "-o", ws["root"] / "t.csv")
    assert rc == 0, err
    after = (np.geterr(), list(warnings.filters), signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    assert after == before


# --- 5. option bounds ------------------------------------------------------------------------

BAD_OPTIONS = [
    (["learn", "{d0}", "{d1}", "--seed", "-1"], "--seed"),
    (["learn", "{d0}", "{d1}", "--seed", str(2**32)], "--seed"),
    (["learn", "{d0}", "{d1}", "--samples", "0"], "--samples"),
    (["learn", "{d0}", "{d1}", "--samples", "1000000000"], "--samples"),
    (["learn", "{d0}", "{d1}", "--components", "0"], "--components"),
    (["learn", "{d0}", "{d1}", "--components", "10000000"], "--components"),
    (["learn", "{d0}", "{d1}", "--reference", "-1"], "--reference"),
    (["learn", "{d0}", "{d1}", "--reference", "2"], "--reference"),
    (["reproduce", "{model}", "--cycles", "0"], "--cycles"),
    (["reproduce", "{model}", "--cycles", "1e9"], "--cycles"),
    (["reproduce", "{model}", "--cycles", "nan"], "--cycles"),
    (["reproduce", "{model}", "--cycles", "inf"], "--cycles"),
    (["reproduce", "{model}", "--dt", "0"], "--dt"),
    (["reproduce", "{model}", "--dt", "1e-300"], "--dt"),
    (["reproduce", "{model}", "--dt", "1e9"], "--dt"),
    (["reproduce", "{model}", "--dt", "nan"], "--dt"),
    (["reproduce", "{model}", "--tau", "0"], "--tau"),
    (["reproduce", "{model}", "--tau", "-1"], "--tau"),
    (["reproduce", "{model}", "--tau", "1e-9"], "--tau"),
    (["reproduce", "{model}", "--tau", "1e9"], "--tau"),
    (["reproduce", "{model}", "--cycles", "1000", "--dt", "1e-5"], "steps"),
    (["reproduce", "{model}", "--start", "1,2"], "--start"),
    (["reproduce", "{model}", "--start", "nan,0,0"], "--start"),
    (["synth", "{root}/s", "--demos", "0"], "--demos"),
    (["synth", "{root}/s", "--demos", "100000000"], "--demos"),
    (["synth", "{root}/s", "--seed", "-1"], "--seed"),
    (["compare", "{d0}", "{d1}", "--seed", "-1"], "--seed"),
    (["compare", "{d0}", "{d1}", "--components", "-3"], "--components"),
    (["simulate", "{model}", "--mode", "autonomous", "--seed", "-1"], "--seed"),
    (["simulate", "{model}", "--operator", "reactive", "--operator-axes", "y,y"], "--operator-axes"),
    (["simulate", "{model}", "--operator", "reactive", "--operator-axes", "x,y,x"], "--operator-axes"),
    (["simulate", "{model}", "--operator", "reactive", "--operator-axes", ","], "--operator-axes"),
    (["simulate", "{model}", "--operator", "{op}", "--speed", "1e-6"], "--speed"),
    (["simulate", "{model}", "--operator", "{op}", "--speed", "0"], "--speed"),
    (["simulate", "{model}", "--operator", "{op}", "--speed", "1e9"], "--speed"),
    (["simulate", "{model}", "--operator", "{op}", "--speed", "nan"], "--speed"),
    (["simulate", "{model}", "--operator", "{op}", "--autonomous-after", "2"], "--autonomous-after"),
    (["study", "{model}", "--seed", "-1"], "--seed"),
    (["study", "{model}", "--subjects", "0"], "--subjects"),
    (["study", "{model}", "--subjects", "1000000"], "--subjects"),
    (["study", "{model}", "--trials", "0"], "--trials"),
    (["study", "{model}", "--trials", "1000000"], "--trials"),
    (["study", "{model}", "--workers", "0"], "--workers"),
    (["study", "{model}", "--workers", "100000"], "--workers"),
    (["study", "{model}", "--operator-axes", "y,y", "--subjects", "1", "--trials", "1"], "--operator-axes"),
    (["demo", "--seed", "-1"], "--seed"),
    (["demo", "--subjects", "0"], "--subjects"),
    (["demo", "--trials", "1000000"], "--trials"),
    (["demo", "--workers", "-2"], "--workers"),
]


def _output_option(argv: list[str]) -> list[str]:
    if argv[0] in ("synth",):
        return []
    if argv[0] == "demo":
        return ["-o", "{root}/out"]
    return ["-o", "{root}/" + ("out" if argv[0] in ("compare", "study") else "out.csv")]


@pytest.mark.parametrize("argv, option", BAD_OPTIONS, ids=[" ".join(a[:1] + a[-2:]) for a, _ in BAD_OPTIONS])
def test_bad_options_give_one_line(capsys, ws, argv, option):
    fill = {"d0": ws["demos"][0], "d1": ws["demos"][1], "model": ws["model"], "op": ws["op"], "root": ws["root"]}
    args = [a.format(**fill) for a in argv + _output_option(argv)]
    before = snapshot(ws["root"])
    t0 = time.perf_counter()
    rc, _out, err = run(capsys, *args)
    assert_refused(rc, err, option)
    assert snapshot(ws["root"]) == before
    assert time.perf_counter() - t0 < 30  # refused up front, not after the work

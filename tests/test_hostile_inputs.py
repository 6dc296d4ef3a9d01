"""Hostile input files: special files, size limits, zip bombs, huge numbers, tiny time steps,
huge recordings and random corruption of valid demos (issue 15, part B).

The contract: a :class:`TeleprimError` with one line naming the file (and the line or data row
where there is one), exit status 2 from the command line, nothing written, no hang.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim import TeleprimError
from teleprim.cli import main
from teleprim.data import demos as demos_mod
from teleprim.data import table as table_mod
from teleprim.data.demos import (
    MIN_TIME_STEP,
    POSITION_LIMIT,
    STEP_RESOLUTION,
    TIME_LIMIT,
    Demo,
    first_bad_row,
)
from teleprim.data.synth import load_truth
from teleprim.inputs import LIMIT_VARIABLE, json_depth, read_json, size_limit
from teleprim.io import write_csv as tio_write_csv
from teleprim.sim.operators import load_operator

from helpers import reaching_demos

NAMES = ("x", "y", "z")
LEARN_FAST = ["--kind", "discrete", "--samples", "40", "--components", "3", "-q"]


def one_line_naming(exc: pytest.ExceptionInfo, path) -> str:
    message = str(exc.value)
    assert "\n" not in message
    assert str(path) in message
    return message


def write_demo(path: Path, t: np.ndarray, X: np.ndarray, names=NAMES) -> Path:
    lines = [",".join(("t", *names))]
    lines += [",".join(repr(float(v)) for v in (ti, *row)) for ti, row in zip(t, X)]
    path.write_text("\n".join(lines) + "\n")
    return path


def smooth_demo(n: int = 60, t0: float = 0.0, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    t = t0 + dt * np.arange(n)
    u = np.arange(n) / (n - 1)
    X = np.column_stack([np.sin(3 * u), 10 * np.cos(2 * u), u**2])
    return t, X


@pytest.fixture(scope="module")
def reaching_files(tmp_path_factory) -> list[Path]:
    """Three small reaching demos as CSV, written as ``teleprim`` writes them."""
    root = tmp_path_factory.mktemp("reach")
    paths = []
    for i, demo in enumerate(reaching_demos(offsets=True)):
        path = root / f"reach_{i}.csv"
        tio_write_csv(path, ("t", *demo.names), [demo.t, *demo.X.T])
        paths.append(path)
    return paths


def learn_status(capsys, demos, out: Path) -> tuple[int, str]:
    capsys.readouterr()
    try:
        status = main(["learn", *map(str, demos), *LEARN_FAST, "-o", str(out)])
    except SystemExit as exc:  # pragma: no cover - main returns, it does not exit
        pytest.fail(f"main raised SystemExit({exc.code})")
    return status, capsys.readouterr().err


# --- special files ------------------------------------------------------------------------


def _readers():
    return {
        "demo": teleprim.load_demo,
        "operator": load_operator,
        "model": lambda p: read_json(p, "model"),
        "rig": lambda p: read_json(p, "rig"),
    }


@pytest.mark.parametrize("reader", ["demo", "operator", "model", "rig"])
def test_fifo_without_writer_is_refused_at_once(tmp_path, reader):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    outcome: dict = {}

    def attempt():
        try:
            _readers()[reader](fifo)
        except TeleprimError as exc:
            outcome["error"] = str(exc)
        except Exception as exc:  # noqa: BLE001 - any other exception is the failure reported below
            outcome["other"] = exc

    worker = threading.Thread(target=attempt, daemon=True)
    worker.start()
    worker.join(timeout=10)
    if worker.is_alive():  # pragma: no cover - release the reader blocked in open()
        with open(fifo, "wb"):
            pass
        worker.join(timeout=10)
        pytest.fail("reading a FIFO without a writer blocked")
    assert "other" not in outcome, outcome
    assert str(fifo) in outcome["error"] and "FIFO" in outcome["error"]


def test_fifo_truth_file_is_refused(tmp_path):
    (tmp_path / "truth").mkdir()
    os.mkfifo(tmp_path / "truth" / "progress_00.csv")
    with pytest.raises(TeleprimError) as info:
        load_truth(tmp_path)
    assert "FIFO" in one_line_naming(info, tmp_path / "truth" / "progress_00.csv")


@pytest.mark.parametrize("path, needle", [
    ("/dev/zero", "device"),
    ("/dev/null", "device"),
    ("/proc/self/mem", "/proc"[1:]),
    ("/proc/self/status", "proc"),
])
@pytest.mark.parametrize("reader", ["demo", "operator", "model", "rig"])
def test_devices_and_proc_files_are_refused_unread(path, needle, reader):
    if not os.path.exists(path):
        pytest.skip(f"{path} does not exist here")
    with pytest.raises(TeleprimError) as info:
        _readers()[reader](path)
    assert needle in one_line_naming(info, path)


def test_socket_and_directory_are_refused(tmp_path):
    sock_path = tmp_path / "s.csv"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(sock_path))
        with pytest.raises(TeleprimError) as info:
            teleprim.load_demo(sock_path)
        assert "socket" in one_line_naming(info, sock_path)
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(folder)
    assert "directory" in one_line_naming(info, folder)


def test_special_files_through_the_command_line(capsys, tmp_path, reaching_files):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    for bad in (fifo, Path("/dev/zero"), Path("/proc/self/mem")):
        out = tmp_path / "model.json"
        status, err = learn_status(capsys, [reaching_files[0], bad, reaching_files[1]], out)
        assert status == 2 and str(bad) in err and err.count("\n") == 1
        assert not out.exists()


def _no_search_permission_message() -> str:
    """Load a demo inside a folder without search permission, as an unprivileged user.

    Root bypasses permission bits, so the load runs in a child process that imports teleprim
    as root and then drops to ``nobody`` (uid and gid 65534) before loading.
    """
    top = Path(tempfile.mkdtemp(prefix="teleprim-perm-"))
    try:
        top.chmod(0o755)
        locked = top / "locked"
        locked.mkdir()
        t, X = smooth_demo()
        write_demo(locked / "demo.csv", t, X)
        locked.chmod(0o600)  # read but no search (x) permission
        code = ("import os, sys, teleprim\n"
                "if os.geteuid() == 0:\n"
                "    os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
                "try:\n    teleprim.load_demo(sys.argv[1])\n"
                "except teleprim.TeleprimError as e:\n    print(e)\n")
        proc = subprocess.run([sys.executable, "-c", code, str(locked / "demo.csv")],
                              capture_output=True, text=True, timeout=120, check=True)
        return proc.stdout.strip()
    finally:
        (top / "locked").chmod(0o700)
        for p in sorted(top.rglob("*"), reverse=True):
            p.unlink() if p.is_file() else p.rmdir()
        top.rmdir()


def test_folder_without_search_permission_gives_cannot_read():
    try:
        message = _no_search_permission_message()
    except subprocess.SubprocessError as exc:
        pytest.skip(f"cannot run an unprivileged child here: {exc}")
    assert "demo.csv" in message and "cannot read" in message and "ermission" in message


def test_read_error_is_named(tmp_path, monkeypatch):
    """An I/O error in the middle of a read (what /proc/self/mem gives) is one named line."""
    t, X = smooth_demo()
    path = write_demo(tmp_path / "demo.csv", t, X)
    real_fdopen = os.fdopen

    class Failing(io.RawIOBase):
        def readable(self):
            return True

        def readinto(self, buffer):
            raise OSError(5, "Input/output error")

    def fdopen(fd, *args, **kwargs):
        handle = real_fdopen(fd, *args, **kwargs)
        if os.path.samefile(f"/proc/self/fd/{fd}", path):
            handle.close()
            return io.BufferedReader(Failing())
        return handle

    monkeypatch.setattr(os, "fdopen", fdopen)
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(path)
    assert "Input/output error" in one_line_naming(info, path)


# --- size limits ----------------------------------------------------------------------------


def test_size_limit_parameter_and_environment(tmp_path, monkeypatch):
    t, X = smooth_demo(200)
    path = write_demo(tmp_path / "demo.csv", t, X)
    size = path.stat().st_size
    assert teleprim.load_demo(path, max_bytes=size).n_samples == 200
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(path, max_bytes=size - 1)
    message = one_line_naming(info, path)
    assert f"{size} bytes" in message and LIMIT_VARIABLE in message
    monkeypatch.setenv(LIMIT_VARIABLE, str(size - 1))
    with pytest.raises(TeleprimError):
        teleprim.load_demo(path)
    monkeypatch.setenv(LIMIT_VARIABLE, "1K")
    assert size_limit("demo") == 1024 and size_limit("model") == 1024
    monkeypatch.setenv(LIMIT_VARIABLE, "a lot")
    with pytest.raises(TeleprimError, match=LIMIT_VARIABLE):
        teleprim.load_demo(path)


def test_size_limit_through_the_command_line(capsys, tmp_path, monkeypatch, reaching_files):
    monkeypatch.setenv(LIMIT_VARIABLE, "1000")
    status, err = learn_status(capsys, reaching_files, tmp_path / "m.json")
    assert status == 2 and str(reaching_files[0]) in err and "limit" in err
    assert not (tmp_path / "m.json").exists()


def _npz_with(path: Path, members: dict[str, bytes], compress: bool = True) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def test_npz_bomb_is_refused_before_inflating(tmp_path):
    t, _ = smooth_demo()
    bomb = _npz_with(tmp_path / "bomb.npz", {
        "t.npy": _npy(t), "names.npy": _npy(np.array(NAMES)),
        "X.npy": _npy(np.zeros((2_000_000, 3))),  # 48 MB inflated, ~50 KB on disk
    })
    assert bomb.stat().st_size < 1_000_000
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(bomb, max_bytes=10_000_000)
    assert "inflate" in one_line_naming(info, bomb)


def test_npy_header_declaring_more_than_it_holds(tmp_path):
    t, _ = smooth_demo()
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)})
    liar = _npz_with(tmp_path / "liar.npz", {
        "t.npy": _npy(t), "names.npy": _npy(np.array(NAMES)),
        "X.npy": header.getvalue() + bytes(64),
    })
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(liar)
    assert "declares" in one_line_naming(info, liar)


def test_npz_with_many_members_is_refused(tmp_path):
    t, X = smooth_demo()
    members = {"t.npy": _npy(t), "X.npy": _npy(X), "names.npy": _npy(np.array(NAMES))}
    members.update({f"junk{i}.txt": b"" for i in range(demos_mod.MAX_NPZ_MEMBERS)})
    path = _npz_with(tmp_path / "many.npz", members)
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(path)
    assert "members" in one_line_naming(info, path)


# --- huge numbers and tiny steps ------------------------------------------------------------


def _hostile_values(case: str) -> tuple[np.ndarray, np.ndarray, int, str]:
    """(t, X, 1-based data row at fault, text the message must hold) for a hostile case."""
    t, X = smooth_demo()
    if case == "cell-1e308":
        X[20, 1] = 1e308
        return t, X, 21, "beyond"
    if case == "positions-near-1e306":
        return t, X + 1e306, 1, "beyond"
    if case == "demo-1e200":
        return t, X * 1e200, 1, "beyond"
    if case == "time-ending-at-1e308":
        t[-1] = 1e308
        return t, X, len(t), "seconds"
    if case == "time-beyond-limit":
        return t + 2 * TIME_LIMIT, X, 1, "seconds"
    if case == "steps-1e-300":
        return 1e-300 * np.arange(len(t)), X, 2, "minimum"
    if case == "step-below-minimum":
        t[30] = t[29] + MIN_TIME_STEP / 2
        return t, X, 31, "minimum"
    if case == "step-below-resolution":
        # Times near 1e11 s are 15 us apart in float64; a 1 ms step is known only to 1.5 %.
        return 1e11 + 1e-3 * np.arange(len(t)), X, 2, "resolution"
    raise AssertionError(case)


HOSTILE = ["cell-1e308", "positions-near-1e306", "demo-1e200", "time-ending-at-1e308",
           "time-beyond-limit", "steps-1e-300", "step-below-minimum", "step-below-resolution"]


@pytest.mark.parametrize("case", HOSTILE)
def test_out_of_range_values_are_refused_by_the_api(case):
    t, X, row, needle = _hostile_values(case)
    with pytest.raises(TeleprimError) as info:
        Demo(t=t, X=X, names=NAMES, source="my-demo")
    message = one_line_naming(info, "my-demo")
    assert needle in message and f"data row {row}" in message


@pytest.mark.parametrize("case", HOSTILE)
@pytest.mark.parametrize("fmt", ["csv", "npz"])
def test_out_of_range_values_in_files(tmp_path, case, fmt):
    t, X, row, needle = _hostile_values(case)
    if fmt == "csv":
        path = write_demo(tmp_path / "demo.csv", t, X)
    else:
        path = _npz_with(tmp_path / "demo.npz", {"t.npy": _npy(t), "X.npy": _npy(X),
                                                  "names.npy": _npy(np.array(NAMES))})
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(path)
    message = one_line_naming(info, path)
    assert needle in message and f"data row {row}" in message
    if fmt == "csv":
        assert f"line {row + 1}" in message


@pytest.mark.parametrize("case", ["cell-1e308", "demo-1e200", "time-ending-at-1e308", "steps-1e-300"])
def test_out_of_range_values_through_the_command_line(capsys, tmp_path, case, reaching_files):
    t, X, _, _ = _hostile_values(case)
    bad = write_demo(tmp_path / "bad.csv", t, X[:, :2], names=("a", "b"))
    out = tmp_path / "model.json"
    status, err = learn_status(capsys, [reaching_files[0], bad], out)
    assert status == 2 and str(bad) in err and err.count("\n") == 1
    assert not out.exists()


def test_values_inside_the_limits_learn_without_floating_point_trouble():
    """The bounds are not arbitrary: data scaled up to them learns and reproduces cleanly,
    and the same data with times in Unix seconds (a 100 Hz recording) too."""
    base = reaching_demos(offsets=True)
    scale = POSITION_LIMIT / 20  # the demos span about 10 units
    for shift, gain in [(0.0, scale), (1.7e9, 1.0)]:
        demos = [Demo(t=d.t + shift, X=d.X * gain, names=d.names, source=d.source) for d in base]
        with np.errstate(over="raise", invalid="raise", divide="raise"), warnings.catch_warnings():
            warnings.simplefilter("error")
            model = teleprim.learn(demos, kind="discrete", n_samples=60, components=3)
            traj = model.reproduce(dt=0.01)
        assert np.all(np.isfinite(traj.X))
        # Scale invariance: the reproduction ends where the unscaled one does.
        end = traj.X[-1] / gain
        assert np.allclose(end, base[0].X[-1], atol=0.5)


def test_unix_time_at_10_khz_is_accepted_and_1_khz_at_1e11_is_not():
    t, X = smooth_demo()
    Demo(t=1.8e9 + 1e-4 * np.arange(len(t)), X=X, names=NAMES)  # 420 ulps per step
    with pytest.raises(TeleprimError, match="resolution"):
        Demo(t=1e11 + 1e-3 * np.arange(len(t)), X=X, names=NAMES)  # 66 ulps per step
    assert STEP_RESOLUTION * 1.8e9 < 1e-4 and STEP_RESOLUTION * 1e11 > 1e-3


def test_smoothing_grid_is_bounded():
    """Eight samples 10 ns apart and one 100 s later would need a grid of 10^10 samples."""
    t = np.concatenate([1e-8 * np.arange(8), [100.0]])
    X = np.zeros((9, 1))
    with pytest.raises(TeleprimError, match="grid"):
        Demo(t=t, X=X, names=("x",), source="gappy")


def test_first_bad_row_matches_a_row_by_row_reference():
    """The vectorised check against a plain loop over rows, on random hostile rows."""
    rng = np.random.default_rng(3)
    specials = [np.nan, np.inf, -np.inf, 1e308, -2 * POSITION_LIMIT, 0.0]

    def reference(t, X):
        for i in range(len(t)):
            floor = MIN_TIME_STEP
            if i:
                floor = max(floor, STEP_RESOLUTION * max(abs(t[i]), abs(t[i - 1])))
            if not (math.isfinite(t[i]) and all(math.isfinite(v) for v in X[i])):
                return i, "non-finite"
            if abs(t[i]) > TIME_LIMIT:
                return i, "seconds"
            if any(abs(v) > POSITION_LIMIT for v in X[i]):
                return i, "beyond"
            if i and not t[i] > t[i - 1]:
                return i, "increasing"
            if i and t[i] - t[i - 1] < floor:
                return i, "shorter"
        return None

    for _ in range(300):
        t, X = smooth_demo(30)
        for _ in range(rng.integers(0, 3)):
            i = rng.integers(0, 30)
            if rng.random() < 0.5:
                X[i, rng.integers(0, 3)] = rng.choice(specials)
            else:
                t[i] = rng.choice([np.nan, t[i - 1] if i else 0.0, t[i] + 1e-12, 1e13, -np.inf])
        expected = reference(t, X)
        got = first_bad_row(t, X, NAMES)
        if expected is None:
            assert got is None
        else:
            assert got is not None and got[0] == expected[0] and expected[1] in got[1]
        # Chunk by chunk, as the CSV reader checks: the same first row.
        k = int(rng.integers(1, 30))
        head = first_bad_row(t[:k], X[:k], NAMES)
        tail = first_bad_row(t[k:], X[k:], NAMES, t_before=float(t[k - 1]))
        chunked = head if head is not None else (None if tail is None else (tail[0] + k, tail[1]))
        assert (chunked is None) == (got is None)
        assert chunked is None or chunked[0] == got[0]


# --- the fast reader ------------------------------------------------------------------------


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    values=st.lists(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64),
                             min_size=3, max_size=3), min_size=1, max_size=40),
    blank_after=st.sets(st.integers(0, 40), max_size=5),
    crlf=st.booleans(),
    chunk=st.sampled_from([1, 16, 100, table_mod.CHUNK_BYTES]),
)
def test_reader_agrees_with_the_csv_module(tmp_path_factory, values, blank_after, crlf, chunk):
    """The chunked pyarrow reader gives the same numbers as :mod:`csv` and ``float`` (the
    reference the loader used before), whatever the chunk size, blank lines and line ends."""
    path = tmp_path_factory.mktemp("agree") / "table.csv"
    end = "\r\n" if crlf else "\n"
    lines = ["a,b,c"]
    for i, row in enumerate(values):
        lines.append(",".join(repr(v) for v in row))
        if i in blank_after:
            lines.append("  " if i % 2 else "")
    path.write_bytes((end.join(lines) + end).encode())
    got = table_mod.read_table(path, "demo", chunk_bytes=chunk)
    with open(path, newline="") as handle:
        rows = [r for r in csv.reader(handle) if r and any(c.strip() for c in r)]
    expected = np.array([[float(c) for c in r] for r in rows[1:]])
    assert got.names == ("a", "b", "c")
    np.testing.assert_array_equal(got.as_array(), expected)


def test_bad_line_is_refused_when_its_chunk_is_reached(tmp_path, monkeypatch):
    """A bad row near the start of a big file stops the read there: the parser is called for
    the first chunks only (and for the bisection of the bad one), not for the whole file."""
    n = 200_000
    t = 1e-3 * np.arange(n)
    lines = [f"{v:.3f},{v:.4f}" for v in t]
    lines[1000] = "1.000,oops"
    path = tmp_path / "big.csv"
    path.write_text("t,x\n" + "\n".join(lines) + "\n")
    calls = []
    real = table_mod._parser

    def counting(n_columns, threads):
        parse = real(n_columns, threads)

        def wrapped(data):
            calls.append(len(data))
            return parse(data)

        return wrapped

    monkeypatch.setattr(table_mod, "_parser", counting)
    with pytest.raises(TeleprimError) as info:
        table_mod.read_table(path, "demo", chunk_bytes=64 * 1024)
    assert "line 1002" in one_line_naming(info, path) and "'oops'" in str(info.value)
    assert sum(calls) < 4 * 64 * 1024  # the file is ~3 MB


def _big_csv(path: Path, n: int, last: str | None = None) -> Path:
    """A 1 kHz, 3-DOF recording of ``n`` rows (about 30 bytes a row), written in blocks by
    pyarrow's CSV writer; ``last`` replaces the last row."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    with open(path, "wb") as handle:
        handle.write(b"t,x,y,z\n")
        for start in range(0, n, 1_000_000):
            i = np.arange(start, min(n, start + 1_000_000) - (last is not None and start + 1_000_000 >= n))
            columns = {"t": i / 1000, "x": np.round(np.sin(i / 1e4), 5),
                       "y": np.round(np.cos(i / 1e4), 5), "z": (i % 7).astype(float)}
            sink = pa.BufferOutputStream()
            pacsv.write_csv(pa.table(columns), sink, pacsv.WriteOptions(include_header=False))
            handle.write(sink.getvalue().to_pybytes())
        if last is not None:
            handle.write(last.encode() + b"\n")
    return path


@pytest.mark.slow
def test_ten_million_rows_with_a_bad_last_row(tmp_path):
    n = 10_000_000
    path = _big_csv(tmp_path / "long.csv", n, last=f"{n / 1000:.3f},1,nan,2")
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(path)
    message = one_line_naming(info, path)
    assert f"line {n + 1}" in message and f"data row {n}" in message and "non-finite" in message
    # The same file with another last line: a value that is not a number.
    data = path.read_bytes()[-100:]
    with open(path, "r+b") as handle:
        handle.truncate(path.stat().st_size - (len(data) - data[:-1].rfind(b"\n") - 1))
        handle.seek(0, os.SEEK_END)
        handle.write(f"{n / 1000:.3f},1,x,2\n".encode())
    with pytest.raises(TeleprimError) as info:
        teleprim.load_demo(path)
    assert f"line {n + 1} holds 'x' in column 'y'" in one_line_naming(info, path)


def test_million_rows_load_exactly(tmp_path):
    n = 1_000_000
    path = _big_csv(tmp_path / "long.csv", n)
    demo = teleprim.load_demo(path)
    assert demo.n_samples == n and demo.X.shape == (n, 3)
    np.testing.assert_array_equal(demo.t[[0, 1, -1]], [0.0, 0.001, (n - 1) / 1000])
    np.testing.assert_allclose(demo.X[-1, :2], [np.sin((n - 1) / 1e4), np.cos((n - 1) / 1e4)], atol=1e-5)


# --- JSON depth -----------------------------------------------------------------------------


def _json_depth_reference(text: str) -> int:
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet='[]{}"\\ab,:1 ', max_size=60))
def test_json_depth_matches_a_character_scan(text):
    assert json_depth(text) == _json_depth_reference(text)


def test_json_depth_of_a_deep_bomb(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(TeleprimError) as info:
        read_json(path, "model")
    assert "100001 levels" in one_line_naming(info, path)
    assert json_depth(json.dumps({"s": "[[[[" * 1000, "v": [[1]]})) == 3


# --- random corruption ----------------------------------------------------------------------


def _mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    buf = bytearray(data)
    for op, where, value in ops:
        i = where % (len(buf) + 1)
        if op == "flip" and buf:
            buf[i % len(buf)] ^= 1 << (value % 8)
        elif op == "set" and buf:
            buf[i % len(buf)] = value % 256
        elif op == "insert":
            buf[i:i] = bytes([value % 256])
        elif op == "delete" and buf:
            del buf[i % len(buf)]
        elif op == "truncate":
            del buf[i:]
    return bytes(buf)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=st.lists(st.tuples(st.sampled_from(["flip", "set", "insert", "delete", "truncate"]),
                              st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=4))
def test_random_byte_mutations_of_a_demo_through_learn(capsys, tmp_path_factory, reaching_files, ops):
    """Exit 0 or 2 and never an exception; on 2, one line naming a file and no output."""
    root = tmp_path_factory.mktemp("mutated")
    bad = root / "mutated.csv"
    bad.write_bytes(_mutate(reaching_files[1].read_bytes(), ops))
    out = root / "model.json"
    unraisable = []  # "Exception ignored in ..." (a callback's error) would print a traceback
    hook, sys.unraisablehook = sys.unraisablehook, unraisable.append
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a dependency's warning is a contract break too
            status, err = learn_status(capsys, [reaching_files[0], bad, reaching_files[2]], out)
    finally:
        sys.unraisablehook = hook
    assert not unraisable, unraisable[0].exc_value
    assert status in (0, 2), err
    if status == 2:
        assert err.count("\n") == 1 and err.startswith("teleprim: error: ")
        assert not out.exists()
    else:
        assert out.exists() and not err

"""Tests of demonstration files: CSV and NPZ loading, validation, and re-sampling."""

from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest
from scipy.interpolate import interp1d

import teleprim
from teleprim import TeleprimError
from teleprim.data.demos import MIN_SAMPLES, Demo, resample

NAMES = ("x", "y", "z")


def make_demo(n: int = 40, t0: float = 0.5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Irregularly sampled, strictly increasing times starting at ``t0`` and smooth positions."""
    rng = np.random.default_rng(seed)
    t = t0 + np.cumsum(rng.uniform(0.005, 0.02, n)) - 0.005
    X = np.column_stack([np.sin(3 * t), np.cos(2 * t) * 10.0, t**2 - 1.0])
    return t, X


def write_csv(path, t, X, names=NAMES, header=None) -> os.PathLike:
    """A demo CSV with full float precision (repr), so that a round trip is exact."""
    lines = [header if header is not None else ",".join(("t", *names))]
    lines += [",".join(repr(float(v)) for v in (ti, *row)) for ti, row in zip(t, X)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_npz(path, **arrays) -> os.PathLike:
    with open(path, "wb") as handle:  # a handle: np.savez must not append ".npz" itself
        np.savez(handle, **arrays)
    return path


def refused(path, *paths) -> str:
    """The message of the TeleprimError that loading ``path`` (with ``paths``) raises."""
    with pytest.raises(TeleprimError) as info:
        if paths:
            teleprim.load_demos([path, *paths])
        else:
            teleprim.load_demo(path)
    message = str(info.value)
    assert "\n" not in message
    return message


# --- round trips ---------------------------------------------------------------------


def test_csv_round_trip(tmp_path):
    t, X = make_demo()
    path = write_csv(tmp_path / "demo.csv", t, X)
    demo = teleprim.load_demo(path)
    assert isinstance(demo, Demo)
    np.testing.assert_array_equal(demo.t, t)
    np.testing.assert_array_equal(demo.X, X)
    assert demo.names == NAMES
    assert demo.source == str(path)
    assert demo.n_samples == len(t)
    assert demo.duration == pytest.approx(t[-1] - t[0])


def test_csv_written_by_teleprim_round_trips(tmp_path):
    """What ``teleprim synth`` writes (10 significant digits) loads back to those digits."""
    from teleprim.io import write_csv as tio_write_csv

    t, X = make_demo()
    path = tmp_path / "demo.csv"
    tio_write_csv(path, ("t", *NAMES), [t, *X.T])
    demo = teleprim.load_demo(path)
    np.testing.assert_allclose(demo.t, t, rtol=1e-9)
    np.testing.assert_allclose(demo.X, X, rtol=1e-9, atol=1e-12)
    assert demo.names == NAMES


def test_csv_tolerates_blank_lines_and_spaces_in_header(tmp_path):
    t, X = make_demo(12)
    path = write_csv(tmp_path / "demo.csv", t, X, header="t, x ,y,  z")
    path.write_text(path.read_text() + "\n\n")
    demo = teleprim.load_demo(path)
    assert demo.names == NAMES
    assert demo.n_samples == 12


def test_npz_round_trip(tmp_path):
    t, X = make_demo()
    path = write_npz(tmp_path / "demo.npz", t=t, X=X, names=np.array(NAMES))
    demo = teleprim.load_demo(path)
    np.testing.assert_array_equal(demo.t, t)
    np.testing.assert_array_equal(demo.X, X)
    assert demo.names == NAMES
    assert demo.source == str(path)


def test_npz_single_dof(tmp_path):
    t, X = make_demo()
    path = write_npz(tmp_path / "one.npz", t=t, X=X[:, 0], names=np.array("x"))
    demo = teleprim.load_demo(path)
    assert demo.X.shape == (len(t), 1)
    assert demo.names == ("x",)


def test_load_demos_mixes_csv_and_npz_in_order(tmp_path):
    t0, X0 = make_demo(30, seed=1)
    t1, X1 = make_demo(50, seed=2)
    a = write_csv(tmp_path / "a.csv", t0, X0)
    b = write_npz(tmp_path / "b.NPZ", t=t1, X=X1, names=np.array(NAMES))
    demos = teleprim.load_demos([a, str(b)])
    assert [d.source for d in demos] == [str(a), str(b)]
    assert [d.n_samples for d in demos] == [30, 50]
    np.testing.assert_array_equal(demos[1].X, X1)


def test_load_demos_accepts_one_path(tmp_path):
    t, X = make_demo()
    path = write_csv(tmp_path / "a.csv", t, X)
    demos = teleprim.load_demos(path)
    assert len(demos) == 1 and demos[0].source == str(path)


def test_minimum_number_of_samples_is_accepted(tmp_path):
    t, X = make_demo(MIN_SAMPLES)
    assert teleprim.load_demo(write_csv(tmp_path / "a.csv", t, X)).n_samples == MIN_SAMPLES


# --- validation: CSV ------------------------------------------------------------------


def _csv_case(tmp_path, name):
    """Write the CSV of validation case ``name``; returns its path."""
    t, X = make_demo()
    path = tmp_path / f"{name}.csv"
    if name == "too-few-samples":
        return write_csv(path, t[: MIN_SAMPLES - 1], X[: MIN_SAMPLES - 1])
    if name == "nan":
        X[5, 1] = np.nan
        return write_csv(path, t, X)
    if name == "inf":
        X[7, 2] = np.inf
        return write_csv(path, t, X)
    if name == "minus-inf":
        X[3, 0] = -np.inf
        return write_csv(path, t, X)
    if name == "nan-time":
        t[9] = np.nan
        return write_csv(path, t, X)
    if name == "repeated-time":
        t[10] = t[9]
        return write_csv(path, t, X)
    if name == "decreasing-time":
        t[10], t[11] = t[11], t[10]
        return write_csv(path, t, X)
    if name == "duplicate-names":
        return write_csv(path, t, X, names=("x", "y", "x"))
    if name == "empty":
        path.write_text("")
        return path
    if name == "blank":
        path.write_text("\n  \n\n")
        return path
    if name == "header-only":
        path.write_text("t,x,y,z\n")
        return path
    if name == "no-t-column":
        return write_csv(path, t, X, header="time,x,y,z")
    if name == "no-dof-columns":
        path.write_text("t\n" + "\n".join(repr(float(v)) for v in t) + "\n")
        return path
    if name == "non-numeric":
        write_csv(path, t, X)
        lines = path.read_text().splitlines()
        lines[4] = lines[4].split(",")[0] + ",abc,1,2"
        path.write_text("\n".join(lines) + "\n")
        return path
    if name == "ragged-row":
        write_csv(path, t, X)
        lines = path.read_text().splitlines()
        lines[6] = ",".join(lines[6].split(",")[:3])
        path.write_text("\n".join(lines) + "\n")
        return path
    if name == "not-text":
        path.write_bytes(b"\xff\xfe\x00\x81\x9c" * 64)
        return path
    if name == "oversized-field":
        # A field longer than the csv module's limit: still a bad file, not a crash.
        write_csv(path, t, X)
        lines = path.read_text().splitlines()
        lines[4] = lines[4].split(",")[0] + "," + "1" * 200_000 + ",1,2"
        path.write_text("\n".join(lines) + "\n")
        return path
    raise AssertionError(name)


CSV_CASES = {
    "too-few-samples": "at least",
    "nan": "non-finite",
    "inf": "non-finite",
    "minus-inf": "non-finite",
    "nan-time": "non-finite",
    "repeated-time": "increasing",
    "decreasing-time": "increasing",
    "duplicate-names": "duplicate",
    "empty": "empty",
    "blank": "empty",
    "header-only": "no samples",
    "no-t-column": "'t'",
    "no-dof-columns": "DOF",
    "non-numeric": "not a number",
    "ragged-row": "fields",
    "not-text": "",
    "oversized-field": "",
}


@pytest.mark.parametrize("case", list(CSV_CASES))
def test_invalid_csv_is_refused_naming_the_file(tmp_path, case):
    path = _csv_case(tmp_path, case)
    message = refused(path)
    assert str(path) in message
    assert CSV_CASES[case] in message


def test_row_of_the_problem_is_reported(tmp_path):
    t, X = make_demo()
    X[5, 1] = np.nan  # data row 6 of the file
    message = refused(write_csv(tmp_path / "a.csv", t, X))
    assert "row 6" in message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.csv"
    message = refused(path)
    assert str(path) in message and "no such file" in message


def test_directory_is_refused(tmp_path):
    path = tmp_path / "folder.csv"
    path.mkdir()
    message = refused(path)
    assert str(path) in message and "directory" in message


def test_permission_denied(tmp_path, make_unreadable):
    t, X = make_demo()
    path = make_unreadable(write_csv(tmp_path / "locked.csv", t, X))
    message = refused(path)
    assert str(path) in message and "permission" in message.lower()


def test_different_dof_names_between_files(tmp_path):
    t, X = make_demo()
    a = write_csv(tmp_path / "a.csv", t, X)
    b = write_csv(tmp_path / "b.csv", t, X, names=("x", "y", "w"))
    message = refused(a, b)
    assert str(b) in message and str(a) in message


def test_different_dof_order_between_files(tmp_path):
    t, X = make_demo()
    a = write_csv(tmp_path / "a.csv", t, X)
    b = write_csv(tmp_path / "b.csv", t, X, names=("y", "x", "z"))
    assert str(b) in refused(a, b)


def test_different_dof_count_between_csv_and_npz(tmp_path):
    t, X = make_demo()
    a = write_csv(tmp_path / "a.csv", t, X)
    b = write_npz(tmp_path / "b.npz", t=t, X=X[:, :2], names=np.array(["x", "y"]))
    assert str(b) in refused(a, b)


def test_in_memory_demo_is_validated_with_its_label():
    t, X = make_demo()
    X[2, 0] = np.nan
    with pytest.raises(TeleprimError, match="my-label"):
        Demo(t=t, X=X, names=NAMES, source="my-label")


# --- validation: NPZ ------------------------------------------------------------------


class _Tripwire:
    """Unpickling this object creates the directory ``marker``: proof that a file was unpickled."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


@pytest.mark.parametrize("missing", ["t", "X", "names"])
def test_npz_missing_array(tmp_path, missing):
    t, X = make_demo()
    arrays = {"t": t, "X": X, "names": np.array(NAMES)}
    del arrays[missing]
    path = write_npz(tmp_path / "demo.npz", **arrays)
    message = refused(path)
    assert str(path) in message and missing in message


@pytest.mark.parametrize("field", ["names", "X", "t"])
def test_npz_object_array_is_refused_without_unpickling(tmp_path, field):
    t, X = make_demo()
    marker = tmp_path / "unpickled"
    arrays = {"t": t, "X": X, "names": np.array(NAMES)}
    payload = np.empty(len(arrays[field]) if field != "X" else X.shape, dtype=object)
    payload.flat[:] = 1.0 if field != "names" else "x"
    payload.flat[0] = _Tripwire(str(marker))
    arrays[field] = payload
    path = write_npz(tmp_path / "demo.npz", **arrays)

    # The tripwire works: unpickling on purpose sets it off.
    with np.load(path, allow_pickle=True) as data:
        data[field]
    assert marker.exists()
    os.rmdir(marker)

    message = refused(path)
    assert str(path) in message
    assert not marker.exists(), "load_demo unpickled an object array from a user file"


def test_npz_object_names_array_is_refused(tmp_path):
    t, X = make_demo()
    path = write_npz(tmp_path / "demo.npz", t=t, X=X, names=np.array(list(NAMES), dtype=object))
    assert str(path) in refused(path)


@pytest.mark.parametrize("what", ["bool-X", "string-X", "string-t"])
def test_npz_non_numeric_arrays(tmp_path, what):
    t, X = make_demo()
    arrays = {"t": t, "X": X, "names": np.array(NAMES)}
    if what == "bool-X":
        arrays["X"] = X > 0
    elif what == "string-X":
        arrays["X"] = X.astype(str)
    else:
        arrays["t"] = t.astype(str)
    path = write_npz(tmp_path / "demo.npz", **arrays)
    assert str(path) in refused(path)


@pytest.mark.parametrize("what", ["nan", "inf", "non-increasing", "too-few", "duplicate-names",
                                  "names-count", "time-2d"])
def test_npz_validation(tmp_path, what):
    t, X = make_demo()
    names = np.array(NAMES)
    if what == "nan":
        X[4, 0] = np.nan
    elif what == "inf":
        t[4] = np.inf
    elif what == "non-increasing":
        t[6] = t[5]
    elif what == "too-few":
        t, X = t[:5], X[:5]
    elif what == "duplicate-names":
        names = np.array(["x", "x", "z"])
    elif what == "names-count":
        names = np.array(["x", "y"])
    else:
        t = np.column_stack([t, t])
    path = write_npz(tmp_path / "demo.npz", t=t, X=X, names=names)
    assert str(path) in refused(path)


def _broken_npz(path, what):
    t, X = make_demo()
    if what == "truncated":
        write_npz(path, t=t, X=X, names=np.array(NAMES))
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif what == "empty":
        path.write_bytes(b"")
    elif what == "text":
        path.write_text("t,x,y,z\n0,1,2,3\n")
    elif what == "npy-inside":
        with open(path, "wb") as handle:
            np.save(handle, X)
    elif what == "zip-of-other-things":
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("readme.txt", "not arrays")
    else:
        raise AssertionError(what)
    return path


@pytest.mark.parametrize("what", ["truncated", "empty", "text", "npy-inside", "zip-of-other-things"])
def test_broken_npz_is_refused_naming_the_file(tmp_path, what):
    path = _broken_npz(tmp_path / "demo.npz", what)
    assert str(path) in refused(path)


# --- re-sampling ------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 7, 100, 1000])
def test_resample_is_evenly_spaced_over_own_duration(n):
    t, X = make_demo(60, t0=3.25)
    demo = Demo(t=t, X=X, names=NAMES)
    tn, Xn = resample(demo, n)
    assert tn.shape == (n,) and Xn.shape == (n, 3)
    assert tn[0] == t[0] and tn[-1] == pytest.approx(t[-1], abs=1e-12)
    np.testing.assert_allclose(np.diff(tn), demo.duration / (n - 1), rtol=1e-9)
    np.testing.assert_allclose(Xn[0], X[0])
    np.testing.assert_allclose(Xn[-1], X[-1])


def test_resample_matches_linear_interpolation():
    t, X = make_demo(80, t0=-1.0, seed=4)
    demo = Demo(t=t, X=X, names=NAMES)
    tn, Xn = resample(demo, 333)
    expected = interp1d(t, X, axis=0, kind="linear")(tn)
    np.testing.assert_allclose(Xn, expected, rtol=1e-12, atol=1e-12)


def test_resample_is_exact_on_piecewise_linear_motion():
    t = np.array([0.0, 0.1, 0.35, 0.4, 0.9, 1.0, 1.3, 2.0])
    X = np.column_stack([2.0 * t + 1.0, -3.0 * t])
    demo = Demo(t=t, X=X, names=("a", "b"))
    tn, Xn = resample(demo, 21)
    np.testing.assert_allclose(tn, np.linspace(0.0, 2.0, 21))
    np.testing.assert_allclose(Xn, np.column_stack([2.0 * tn + 1.0, -3.0 * tn]), atol=1e-12)


def test_resample_different_durations_get_the_same_count():
    a = Demo(*make_demo(30, seed=1), names=NAMES)
    b = Demo(*make_demo(90, seed=2), names=NAMES)
    ta, _ = resample(a, 50)
    tb, _ = resample(b, 50)
    assert len(ta) == len(tb) == 50
    assert ta[-1] - ta[0] == pytest.approx(a.duration)
    assert tb[-1] - tb[0] == pytest.approx(b.duration)


def test_resample_needs_two_samples():
    demo = Demo(*make_demo(), names=NAMES)
    with pytest.raises(ValueError):
        resample(demo, 1)

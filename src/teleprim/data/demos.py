"""Demonstrations: loading, validation and re-sampling.

A demonstration is a time series of positions, one column per degree of freedom (DOF).
Files are CSV with a header row (``t`` first, then one named column per DOF) or NPZ with
arrays ``t`` (n,), ``X`` (n, D) and ``names`` (D,). Units are the recordings' own.
"""

from __future__ import annotations

import csv
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleprim.errors import TeleprimError
from teleprim.numerics.series import interp_columns

#: Fewest samples a demonstration may have: the smoothing derivative filter needs a window.
MIN_SAMPLES = 8


@dataclass(frozen=True)
class Demo:
    """One demonstration.

    Attributes
    ----------
    t : array, shape (n_samples,)
        Sample times in seconds, strictly increasing.
    X : array, shape (n_samples, n_dofs)
        Positions.
    names : tuple of str
        DOF names, one per column of ``X``.
    source : str
        Where the demo came from (a file path or a label), used in messages.
    """

    t: np.ndarray
    X: np.ndarray
    names: tuple[str, ...]
    source: str = field(default="<memory>")

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        X = np.asarray(self.X, dtype=float)
        if X.ndim == 1:
            X = X[:, None]
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        validate_demo(self)

    @property
    def duration(self) -> float:
        """Time from the first to the last sample, in seconds."""
        return float(self.t[-1] - self.t[0])

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])


def validate_demo(demo: Demo) -> None:
    """Raise :class:`TeleprimError` naming ``demo.source`` if the demo is unusable."""
    src = demo.source
    t, X = demo.t, demo.X
    if t.ndim != 1:
        raise TeleprimError(f"{src}: time must be one column")
    if X.ndim != 2 or X.shape[0] != t.shape[0]:
        raise TeleprimError(f"{src}: positions must have one row per time sample")
    if X.shape[1] == 0:
        raise TeleprimError(f"{src}: no DOF columns after 't'")
    if len(demo.names) != X.shape[1]:
        raise TeleprimError(f"{src}: {len(demo.names)} DOF names for {X.shape[1]} columns")
    if len(set(demo.names)) != len(demo.names):
        raise TeleprimError(f"{src}: duplicate DOF names {list(demo.names)}")
    if t.shape[0] < MIN_SAMPLES:
        raise TeleprimError(f"{src}: {t.shape[0]} samples, at least {MIN_SAMPLES} are needed")
    bad = ~np.isfinite(X)
    if not np.all(np.isfinite(t)) or bad.any():
        if not np.all(np.isfinite(t)):
            row = int(np.argmin(np.isfinite(t)))
        else:
            row = int(np.argmax(bad.any(axis=1)))
        raise TeleprimError(f"{src}: non-finite value (NaN or inf) in data row {row + 1}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        row = int(np.argmax(dt <= 0)) + 1
        raise TeleprimError(f"{src}: time is not strictly increasing at data row {row + 1}")


def _load_csv(path: Path) -> Demo:
    try:
        # utf-8-sig: spreadsheet exports often start with a byte-order mark.
        with path.open(newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except UnicodeDecodeError:
        raise TeleprimError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise TeleprimError(f"{path}: not a readable CSV file ({exc})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise TeleprimError(f"{path}: empty file")
    header = [c.strip() for c in rows[0]]
    if header[0] != "t":
        raise TeleprimError(f"{path}: the first header column must be 't', found {header[0]!r}")
    if len(header) < 2:
        raise TeleprimError(f"{path}: no DOF columns after 't'")
    data = []
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TeleprimError(f"{path}: line {i} has {len(row)} fields, header has {len(header)}")
        try:
            data.append([float(c) for c in row])
        except ValueError:
            raise TeleprimError(f"{path}: line {i} holds a value that is not a number") from None
    if not data:
        raise TeleprimError(f"{path}: header only, no samples")
    arr = np.asarray(data, dtype=float)
    return Demo(t=arr[:, 0], X=arr[:, 1:], names=tuple(header[1:]), source=str(path))


def _load_npz(path: Path) -> Demo:
    try:
        # allow_pickle=False: never unpickle user files.
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise TeleprimError(f"{path}: not a readable NPZ file ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise TeleprimError(f"{path}: not an NPZ archive (a single array?); expected arrays t, X, names")
    try:
        with data:
            missing = [k for k in ("t", "X", "names") if k not in data.files]
            if missing:
                raise TeleprimError(f"{path}: NPZ lacks array(s) {', '.join(missing)}")
            t, X, names = data["t"], data["X"], data["names"]
    except TeleprimError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise TeleprimError(f"{path}: not a readable NPZ file ({exc.__class__.__name__}: {exc})") from None
    if not np.issubdtype(np.asarray(t).dtype, np.number) or not np.issubdtype(
        np.asarray(X).dtype, np.number
    ):
        raise TeleprimError(f"{path}: 't' and 'X' must be numeric arrays")
    return Demo(t=t, X=X, names=tuple(str(n) for n in np.atleast_1d(names)), source=str(path))


def load_demo(path: str | os.PathLike[str]) -> Demo:
    """Load one demonstration from a CSV or NPZ file.

    Raises
    ------
    TeleprimError
        If the file is missing, unreadable or holds invalid data.
    """
    path = Path(path)
    if not path.exists():
        raise TeleprimError(f"{path}: no such file")
    if path.is_dir():
        raise TeleprimError(f"{path}: is a directory, not a demo file")
    try:
        if path.suffix.lower() == ".npz":
            return _load_npz(path)
        return _load_csv(path)
    except PermissionError:
        raise TeleprimError(f"{path}: permission denied") from None


def load_demos(paths: Sequence[str | os.PathLike[str]]) -> list[Demo]:
    """Load several demonstrations and check that they share DOF names.

    Parameters
    ----------
    paths : sequence of path-like
        CSV or NPZ files.

    Returns
    -------
    list of Demo
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    demos = [load_demo(p) for p in paths]
    check_same_dofs(demos)
    return demos


def check_same_dofs(demos: Sequence[Demo]) -> None:
    """Raise :class:`TeleprimError` if the demos do not all have the first demo's DOF names."""
    if not demos:
        raise TeleprimError("no demonstrations given")
    first = demos[0]
    for d in demos[1:]:
        if d.names != first.names:
            raise TeleprimError(
                f"{d.source}: DOF names {list(d.names)} differ from {list(first.names)} "
                f"in {first.source}"
            )


def resample(demo: Demo, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Linearly re-sample a demo to ``n`` equally spaced times over its own duration.

    Every demo then weighs the same in the EM, whatever its length (Sec. 2.2).

    Returns
    -------
    t : array, shape (n,)
    X : array, shape (n, n_dofs)
    """
    if n < 2:
        raise ValueError("n must be at least 2")
    t = np.linspace(demo.t[0], demo.t[-1], n)
    X = interp_columns(t, demo.t, demo.X)
    return t, X


def median_rate(demo: Demo) -> float:
    """Median sampling rate in Hz."""
    return 1.0 / float(np.median(np.diff(demo.t)))



"""Demonstrations: loading, validation and re-sampling.

A demonstration is a time series of positions, one column per degree of freedom (DOF).
Files are CSV with a header row (``t`` first, then one named column per DOF) or NPZ with
arrays ``t`` (n,), ``X`` (n, D) and ``names`` (D,). Units are the recordings' own.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleprim.data.table import read_table
from teleprim.errors import ArgumentError, InputFileError, TeleprimError
from teleprim.inputs import check_input, open_input, size_limit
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
    units : str or None
        The length unit of ``X`` when the recording says it (a ROS 2 bag: ``"m"``, or
        ``"mm"`` converted); None when it does not (CSV, NPZ: the recording's own units).
        A model learned from demos that share a unit records it.
    """

    t: np.ndarray
    X: np.ndarray
    names: tuple[str, ...]
    source: str = field(default="<memory>")
    units: str | None = None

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


#: Largest |position| accepted, in the recording's units. The pipeline's largest quantities
#: are forcing terms, second derivatives ``~ |dx| / dt^2``, rescaled by the squared ratio of
#: two demos' durations, and the GMM squares them: with ``dt >= MIN_TIME_STEP`` (1e-18 for
#: ``dt^2``), durations within ``TIME_LIMIT`` (a ratio below 1e21, squared 1e42) and up to
#: 1e8 samples summed, ``(1e50 * 2e18 * 1e42)^2 * 1e8 ~ 1e229``: far below the float64 maximum
#: 1.8e308 (kept as margin for the GMM's products). No unit of length or angle comes near it.
POSITION_LIMIT = 1e50

#: Largest |time| accepted, in seconds: 31,700 years (Unix time in seconds fits; Unix time
#: in milliseconds is not seconds).
TIME_LIMIT = 1e12

#: Shortest time step accepted, in seconds (1 GHz sampling): bounds ``1 / dt^2`` above.
MIN_TIME_STEP = 1e-9

#: Shortest time step relative to ``|t|``: 2^-45 = 128 machine epsilons, 128 to 256 units in
#: the last place of a float64 time, so that each step is known to better than 0.8 % and the
#: derivatives built on it are not noise of the float representation (at Unix times in
#: seconds, about 1.8e9, this still admits 10 kHz).
STEP_RESOLUTION = 2.0**-45

#: Most samples of the uniform grid at the median rate on which derivatives are smoothed
#: (``duration / median step``), beyond twice the recording's own samples: a few samples
#: 1 ns apart and then one a second later would otherwise ask for a grid of 10^9 samples.
GRID_LIMIT = 20_000_000


def _shortest_step(t: np.ndarray, block: int = 1 << 20) -> float:
    """``min(diff(t))`` (inf for one sample, NaN if any is NaN), in blocks: no temporary the
    size of ``t`` (80 MB for a 3-hour recording)."""
    shortest = np.inf
    for start in range(0, t.shape[0] - 1, block):
        stop = min(start + block, t.shape[0] - 1)
        step = float(np.min(t[start + 1: stop + 1] - t[start:stop]))
        if math.isnan(step):
            return step
        shortest = min(shortest, step)
    return shortest


def first_bad_row(t: np.ndarray, X: np.ndarray, names: Sequence[str],
                  t_before: float | None = None) -> tuple[int, str] | None:
    """The first row of a demo (or of a stretch of one) whose values are out of range.

    Checked row by row, in this order: finite values; ``|t| <= TIME_LIMIT``; ``|x| <=
    POSITION_LIMIT``; time strictly increasing; the step from the previous row at least
    ``max(MIN_TIME_STEP, STEP_RESOLUTION * |t|)``. Vectorised: a few passes over the arrays.

    Parameters
    ----------
    t : array, shape (m,)
    X : array, shape (m, D)
    names : sequence of str, length D
        DOF names, for the message.
    t_before : float, optional
        The time of the row before ``t[0]`` (when checking a file chunk by chunk).

    Returns
    -------
    (row, reason) or None
        ``row`` is 0-based within ``t``.
    """
    m = t.shape[0]
    if m == 0:
        return None
    # Whole-array reductions first, so that a valid recording costs a few passes over its
    # memory; NaN fails every comparison below and so falls through to the row masks, which
    # find the row at fault.
    with np.errstate(invalid="ignore", over="ignore"):
        shortest = _shortest_step(t)
        first_step = np.inf if t_before is None else t[0] - t_before
        ends = [t[0], t[-1]] + ([] if t_before is None else [t_before])
        reach = max(abs(v) for v in ends)
        floor_all = max(MIN_TIME_STEP, STEP_RESOLUTION * reach)
        if (X.size and reach <= TIME_LIMIT
                and shortest >= floor_all and first_step >= floor_all  # t increases: its ends bound |t|
                and -POSITION_LIMIT <= X.min() and X.max() <= POSITION_LIMIT):
            return None
    prev = np.empty(m)
    prev[1:] = t[:-1]
    prev[0] = np.nan if t_before is None else t_before
    with np.errstate(invalid="ignore", over="ignore"):
        step = t - prev  # NaN on the first row of a demo: compares False below
        floor = np.maximum(MIN_TIME_STEP, STEP_RESOLUTION * np.maximum(np.abs(t), np.abs(prev)))
        checks = [
            ~np.isfinite(t) | ~np.isfinite(X).all(axis=1),
            np.abs(t) > TIME_LIMIT,
            (np.abs(X) > POSITION_LIMIT).any(axis=1),
            step <= 0,
            step < floor,
        ]
    firsts = [int(np.argmax(c)) if c.any() else m for c in checks]
    row = min(firsts)
    if row == m:
        return None
    which = firsts.index(row)
    if which == 0:
        return row, "non-finite value (NaN or inf)"
    if which == 1:
        return row, f"time {t[row]:.6g} s is beyond ±{TIME_LIMIT:g} s (are the times in seconds?)"
    if which == 2:
        j = int(np.argmax(np.abs(X[row]) > POSITION_LIMIT))
        return row, (f"{names[j] if j < len(names) else j!r} = {X[row, j]:.6g} is beyond "
                     f"±{POSITION_LIMIT:g} (squares of positions would overflow)")
    if which == 3:
        return row, "time is not strictly increasing"
    if floor[row] <= MIN_TIME_STEP:
        return row, f"time step {step[row]:.3g} s is shorter than the {MIN_TIME_STEP:g} s minimum"
    return row, (f"time step {step[row]:.3g} s is shorter than {floor[row]:.3g} s, what the "
                 f"float resolution of times near {t[row]:.6g} s allows")


def validate_demo(demo: Demo) -> None:
    """Raise :class:`TeleprimError` naming ``demo.source`` if the demo is unusable.

    Shapes, names and sample count; every value in range (:func:`first_bad_row`); and a
    smoothing grid (duration over median step) within :data:`GRID_LIMIT`.
    """
    src = demo.source
    t, X = demo.t, demo.X
    if t.ndim != 1:
        raise InputFileError(f"{src}: time must be one column")
    if X.ndim != 2 or X.shape[0] != t.shape[0]:
        raise InputFileError(f"{src}: positions must have one row per time sample")
    if X.shape[1] == 0:
        raise InputFileError(f"{src}: no DOF columns after 't'")
    if len(demo.names) != X.shape[1]:
        raise InputFileError(f"{src}: {len(demo.names)} DOF names for {X.shape[1]} columns")
    if len(set(demo.names)) != len(demo.names):
        raise InputFileError(f"{src}: duplicate DOF names {list(demo.names)}")
    if t.shape[0] < MIN_SAMPLES:
        raise InputFileError(f"{src}: {t.shape[0]} samples, at least {MIN_SAMPLES} are needed")
    problem = first_bad_row(t, X, demo.names)
    if problem is not None:
        row, reason = problem
        raise InputFileError(f"{src}: {reason} in data row {row + 1}")
    if (t[-1] - t[0]) / _shortest_step(t) + 1 <= max(GRID_LIMIT, 2 * t.shape[0]):
        return  # the median step is at least the shortest: no need to compute it
    median = float(np.median(np.diff(t)))
    grid = (t[-1] - t[0]) / median + 1
    if grid > max(GRID_LIMIT, 2 * t.shape[0]):
        raise InputFileError(
            f"{src}: a duration of {t[-1] - t[0]:.6g} s at a median step of {median:.3g} s needs "
            f"a smoothing grid of {grid:.3g} samples, more than {max(GRID_LIMIT, 2 * t.shape[0])} "
            f"(long gaps between short steps?)"
        )


def _check_csv_header(path: Path) -> Callable[[list[str]], None]:
    def check(header: list[str]) -> None:
        if header[0] != "t":
            raise InputFileError(f"{path}: the first header column must be 't', found {header[0]!r}")
        if len(header) < 2:
            raise InputFileError(f"{path}: no DOF columns after 't'")
        names = header[1:]
        if len(set(names)) != len(names):
            raise InputFileError(f"{path}: duplicate DOF names {names}")

    return check


def _load_csv(path: Path, max_bytes: int | None) -> Demo:
    names: list[str] = []

    def check_rows(t, X, t_before):
        return first_bad_row(t, X, names, t_before)

    def check_header(header):
        _check_csv_header(path)(header)
        names.extend(header[1:])

    table = read_table(path, "demo", check_header, check_rows, max_bytes=max_bytes)
    return Demo(t=table.first, X=table.rest, names=table.names[1:], source=str(path))


#: Arrays a demo NPZ holds; anything else in the archive is ignored but counted.
NPZ_ARRAYS = ("t", "X", "names")

#: Most members an NPZ demo may have (it needs three).
MAX_NPZ_MEMBERS = 64


def _check_npz_archive(handle, path: Path, limit: int) -> None:
    """Refuse a zip bomb before numpy inflates it.

    Every member's declared size and, for the arrays read, the size their ``.npy`` header
    declares (numpy allocates that before reading) must fit within the demo size limit.
    """
    try:
        with zipfile.ZipFile(handle) as archive:
            members = archive.infolist()
            if len(members) > MAX_NPZ_MEMBERS:
                raise InputFileError(f"{path}: an NPZ archive of {len(members)} members, more than {MAX_NPZ_MEMBERS}")
            total = sum(m.file_size for m in members)
            if total > limit:
                raise InputFileError(
                    f"{path}: its arrays inflate to {total} bytes, more than the {limit}-byte limit "
                    f"for a demo file (set TELEPRIM_MAX_INPUT_BYTES to raise it)"
                )
            for member in members:
                if member.filename.removesuffix(".npy") not in NPZ_ARRAYS:
                    continue
                with archive.open(member) as raw:
                    version = np.lib.format.read_magic(raw)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(raw)
                    elif version == (2, 0):
                        shape, _, dtype = np.lib.format.read_array_header_2_0(raw)
                    else:  # 3.0 only serves structured dtypes with non-Latin-1 field names
                        raise InputFileError(f"{path}: array {member.filename!r} in .npy format {version}")
                declared = int(np.prod(shape, dtype=object)) * max(dtype.itemsize, 1)
                if declared > member.file_size:
                    raise InputFileError(
                        f"{path}: array {member.filename!r} declares {declared} bytes but holds {member.file_size}"
                    )
    finally:
        handle.seek(0)


def _load_npz(path: Path, max_bytes: int | None) -> Demo:
    limit = size_limit("demo", max_bytes)
    with open_input(path, "demo", max_bytes) as handle:
        try:
            _check_npz_archive(handle, path, limit)
            # allow_pickle=False: never unpickle user files.
            data = np.load(handle, allow_pickle=False)
        except TeleprimError:
            raise
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, NotImplementedError,
                RuntimeError, OverflowError) as exc:
            raise InputFileError(f"{path}: not a readable NPZ file ({exc.__class__.__name__}: {exc})") from None
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise InputFileError(f"{path}: not an NPZ archive (a single array?); expected arrays t, X, names")
        try:
            with data:
                missing = [k for k in NPZ_ARRAYS if k not in data.files]
                if missing:
                    raise InputFileError(f"{path}: NPZ lacks array(s) {', '.join(missing)}")
                t, X, names = data["t"], data["X"], data["names"]
        except TeleprimError:
            raise
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError, NotImplementedError,
                RuntimeError, OverflowError) as exc:
            raise InputFileError(f"{path}: not a readable NPZ file ({exc.__class__.__name__}: {exc})") from None
    if not np.issubdtype(np.asarray(t).dtype, np.number) or not np.issubdtype(
        np.asarray(X).dtype, np.number
    ):
        raise InputFileError(f"{path}: 't' and 'X' must be numeric arrays")
    if np.iscomplexobj(t) or np.iscomplexobj(X):
        raise InputFileError(f"{path}: 't' and 'X' must be real, not complex")
    return Demo(t=t, X=X, names=tuple(str(n) for n in np.atleast_1d(names)), source=str(path))


def load_demo(path: str | os.PathLike[str], max_bytes: int | None = None) -> Demo:
    """Load one demonstration from a CSV or NPZ file.

    The file is checked before it is read (:func:`teleprim.inputs.check_input`: a regular
    file within the size limit, ``SIZE_LIMITS["demo"]`` unless ``max_bytes`` or the
    environment variable ``TELEPRIM_MAX_INPUT_BYTES`` says otherwise).

    Parameters
    ----------
    path : path-like
        ``.npz``: arrays ``t``, ``X``, ``names``; anything else: CSV.
    max_bytes : int, optional
        Size limit of the file (and of an NPZ's inflated arrays).

    Raises
    ------
    TeleprimError
        If the file is missing, unreadable, too large or holds invalid data.
    """
    path = Path(path)
    check_input(path, "demo", max_bytes)
    try:
        if path.suffix.lower() == ".npz":
            return _load_npz(path, max_bytes)
        return _load_csv(path, max_bytes)
    except PermissionError:
        raise InputFileError(f"{path}: cannot read (permission denied)") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read ({exc.strerror or exc})") from None


def load_demos(paths: Sequence[str | os.PathLike[str]], **bag_options: object) -> list[Demo]:
    """Load several demonstrations and check that they share DOF names (and units).

    Parameters
    ----------
    paths : sequence of path-like
        CSV or NPZ files, or ROS 2 bags (a rosbag2 folder with ``metadata.yaml``, or a
        ``.mcap`` / ``.db3`` file), which :func:`teleprim.data.rosbag.load_bag` reads: one
        demo per bag, or several where a bag is split.
    **bag_options
        How to read the bags: :class:`teleprim.data.rosbag.BagSelection`'s fields
        (``topic``, ``frame``, ``joints``, ``time``, ``split_gap``, ``split_topic``,
        ``units``). Refused when no path is a bag.

    Returns
    -------
    list of Demo
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    demos: list[Demo] = []
    if any(_is_bag(p) for p in paths):
        # Imported here: rosbags loads only when a bag is read.
        from teleprim.data.rosbag import BagSelection, load_bag

        selection = BagSelection(**bag_options)  # type: ignore[arg-type]
        for p in paths:
            demos.extend(load_bag(p, selection) if _is_bag(p) else [load_demo(p)])
    else:
        if bag_options:
            raise ArgumentError(f"{', '.join(bag_options)}: apply to ROS 2 bags, and no path is one",
                                next(iter(bag_options)))
        demos = [load_demo(p) for p in paths]
    check_same_dofs(demos)
    return demos


def _is_bag(path: str | os.PathLike[str]) -> bool:
    from teleprim.data.rosbag import is_bag

    return is_bag(path)


def check_same_dofs(demos: Sequence[Demo]) -> None:
    """Raise :class:`TeleprimError` if the demos do not all have the first demo's DOF names,
    or two of them say different units."""
    if not demos:
        raise ArgumentError("no demonstrations given", "demos")
    first = demos[0]
    for d in demos[1:]:
        if d.names != first.names:
            raise InputFileError(
                f"{d.source}: DOF names {list(d.names)} differ from {list(first.names)} "
                f"in {first.source}"
            )
    said = [d for d in demos if d.units is not None]
    for d in said[1:]:
        if d.units != said[0].units:
            raise InputFileError(f"{d.source}: units {d.units!r} differ from {said[0].units!r} in {said[0].source}")


def said_units(demos: Sequence[Demo]) -> Demo | None:
    """The first demo that says its unit (:func:`check_same_dofs` has made the others agree),
    or None if none does."""
    return next((d for d in demos if d.units is not None), None)


def common_units(demos: Sequence[Demo]) -> str | None:
    """The unit every demo says, or None if one of them says none."""
    units = {d.units for d in demos}
    return units.pop() if len(units) == 1 else None


def resample(demo: Demo, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Linearly re-sample a demo to ``n`` equally spaced times over its own duration.

    Every demo then weighs the same in the EM, whatever its length (Sec. 2.2).

    Returns
    -------
    t : array, shape (n,)
    X : array, shape (n, n_dofs)
    """
    if n < 2:
        raise ArgumentError("n must be at least 2")
    t = np.linspace(demo.t[0], demo.t[-1], n)
    X = interp_columns(t, demo.t, demo.X)
    return t, X


def median_rate(demo: Demo) -> float:
    """Median sampling rate in Hz."""
    return 1.0 / float(np.median(np.diff(demo.t)))



"""The peg-in-hole task rig and a kinematic evaluator of peg-tip paths against it.

The rig of Sec. 4.1 of the paper is an aluminium plate with four holes under the slave
device. Here it is described by its hole centres in a plane (two of the path's DOFs), the
axis along which the peg is inserted (the third DOF), the height of the plate's top surface
along that axis and the hole and peg radii. Insertion goes toward *negative* insert-axis
values: the tip is below the surface when ``X[:, insert] < plate_height``.

A rig file is JSON::

    {"units": "mm", "plane_axes": ["x", "z"], "insert_axis": "y", "plate_height": 0,
     "hole_radius": 6, "hole_depth": 25, "peg_radius": 2, "holes": [[x, z], ...]}

The evaluator is purely kinematic (no forces): a tip below the surface that is farther than
the clearance ``hole_radius - peg_radius`` from every hole centre, or deeper than the hole,
is in contact with the plate ("collision").
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teleprim import schema as S
from teleprim.errors import InputFileError, TeleprimError
from teleprim.io import write_text

#: Keys of a rig file, in the order they are written.
RIG_KEYS = (
    "units",
    "plane_axes",
    "insert_axis",
    "plate_height",
    "hole_radius",
    "hole_depth",
    "peg_radius",
    "holes",
)

#: Interior points per sub-sampled path segment (see :func:`evaluate_path`).
N_SUBSAMPLES = 8

#: Largest magnitude of any rig length or coordinate, in the rig's units (a kilometre in mm).
MAX_LENGTH = 1e6
#: Most holes a rig may have.
MAX_HOLES = 1000

_AXIS = S.String(max_len=100, nonempty=True)
_LENGTH = S.Number(0, MAX_LENGTH, lo_open=True)

#: The rig file's schema (every key required; :func:`_value_problem` checks the relations).
RIG_SCHEMA = S.Object({
    "units": S.Field(S.String(max_len=32, nonempty=True)),
    "plane_axes": S.Field(S.Array(_AXIS, 2, what="axis names")),
    "insert_axis": S.Field(_AXIS),
    "plate_height": S.Field(S.Number(-MAX_LENGTH, MAX_LENGTH)),
    "hole_radius": S.Field(_LENGTH),
    "hole_depth": S.Field(_LENGTH),
    "peg_radius": S.Field(_LENGTH),
    "holes": S.Field(S.Numbers((None, 2), -MAX_LENGTH, MAX_LENGTH, max_len=MAX_HOLES)),
})


def _value_problem(
    holes: np.ndarray,
    plane_axes: tuple[str, str],
    insert_axis: str,
    plate_height: float,
    hole_radius: float,
    hole_depth: float,
    peg_radius: float,
) -> str | None:
    """Describe what is wrong with already type-checked rig values, or return None."""
    axes = [*plane_axes, insert_axis]
    if len(plane_axes) != 2:
        return f"plane_axes must name 2 axes, got {len(plane_axes)}"
    if any(not a for a in axes):
        return "axis names must not be empty"
    if len(set(axes)) != 3:
        return f"axes {axes} are duplicated: plane_axes and insert_axis must be 3 distinct names"
    for name, v in (
        ("plate_height", plate_height),
        ("hole_radius", hole_radius),
        ("hole_depth", hole_depth),
        ("peg_radius", peg_radius),
    ):
        if not math.isfinite(v):
            return f"{name} is not a finite number"
    lengths = (("hole_radius", hole_radius), ("hole_depth", hole_depth), ("peg_radius", peg_radius))
    for name, v in lengths:
        if v <= 0:
            return f"{name} must be positive, got {v:g}"
    if peg_radius >= hole_radius:
        return f"peg_radius {peg_radius:g} must be smaller than hole_radius {hole_radius:g}"
    if holes.ndim != 2 or holes.shape[1] != 2:
        return "holes must be a list of [a, b] pairs"
    if holes.shape[0] == 0:
        return "no holes"
    if not np.all(np.isfinite(holes)):
        row = int(np.argmax(~np.isfinite(holes).all(axis=1)))
        return f"hole {row} has a non-finite coordinate"
    for name, v in (("plate_height", plate_height), *lengths):
        if abs(v) > MAX_LENGTH:
            return f"{name} {v:g} is beyond the {MAX_LENGTH:g} allowed"
    if np.abs(holes).max() > MAX_LENGTH:
        return f"a hole centre lies beyond the {MAX_LENGTH:g} allowed"
    if holes.shape[0] > MAX_HOLES:
        return f"{holes.shape[0]} holes, more than the {MAX_HOLES} allowed"
    if holes.shape[0] > 1:
        # Two holes closer than a diameter share a bore: no plate has them.
        dist = np.hypot(*(holes[:, None, :] - holes[None, :, :]).transpose(2, 0, 1))
        dist[np.diag_indices_from(dist)] = np.inf
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if dist[i, j] < 2 * hole_radius:
            i, j = min(i, j), max(i, j)
            return (f"holes {i} and {j} overlap: their centres are {dist[i, j]:g} apart, less than "
                    f"a hole's diameter {2 * hole_radius:g}")
    return None


@dataclass(frozen=True, eq=False)
class Rig:
    """A plate with holes for the peg-in-hole task.

    Attributes
    ----------
    holes : array, shape (n_holes, 2)
        Hole centres, in the coordinates of ``plane_axes``.
    plane_axes : tuple of 2 str
        DOF names spanning the plate's plane.
    insert_axis : str
        DOF name along which the peg is inserted; insertion goes toward negative values.
    plate_height : float
        Coordinate of the plate's top surface along ``insert_axis``.
    hole_radius, hole_depth, peg_radius : float
        Hole radius, hole depth below the surface, peg radius (``peg_radius < hole_radius``).
    units : str
        Length unit of all the above; a model that says its unit must be in it
        (:func:`check_units`).
    """

    holes: np.ndarray
    plane_axes: tuple[str, str] = ("x", "z")
    insert_axis: str = "y"
    plate_height: float = 0.0
    hole_radius: float = 6.0
    hole_depth: float = 25.0
    peg_radius: float = 2.0
    units: str = field(default="mm")

    def __post_init__(self) -> None:
        holes = np.array(self.holes, dtype=float)  # a copy: the rig must not alias user data
        if holes.ndim == 1 and holes.size == 2:
            holes = holes[None, :]
        holes.setflags(write=False)
        object.__setattr__(self, "holes", holes)
        object.__setattr__(self, "plane_axes", tuple(str(a) for a in self.plane_axes))
        object.__setattr__(self, "insert_axis", str(self.insert_axis))
        for name in ("plate_height", "hole_radius", "hole_depth", "peg_radius"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "units", str(self.units))
        problem = _value_problem(
            holes,
            self.plane_axes,
            self.insert_axis,
            self.plate_height,
            self.hole_radius,
            self.hole_depth,
            self.peg_radius,
        )
        if problem:
            raise TeleprimError(f"rig: {problem}")

    # Arrays make the generated __eq__ ambiguous; compare by content instead.
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Rig):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_holes(self) -> int:
        return int(self.holes.shape[0])

    @property
    def clearance(self) -> float:
        """Largest planar offset of the peg axis from a hole centre without wall contact."""
        return self.hole_radius - self.peg_radius

    @classmethod
    def from_dict(cls, d: Any, source: str = "<dict>") -> Rig:
        """Build a rig from the JSON structure, validating it against :data:`RIG_SCHEMA`.

        Raises
        ------
        TeleprimError
            Naming ``source``, the field and the first problem found.
        """
        if not isinstance(d, Mapping):
            raise TeleprimError(f"{source}: a rig must be a JSON object, got {S.describe_value(d)}")
        missing = [k for k in RIG_KEYS if k not in d]
        if missing:
            raise TeleprimError(f"{source}: missing key(s) {', '.join(missing)}")
        unknown = sorted(str(k) for k in d if k not in RIG_KEYS)
        if unknown:
            # Usually a typo of a known key; silently ignoring it would use a default.
            raise TeleprimError(f"{source}: unknown key(s) {', '.join(unknown)}")
        try:
            v = S.check(d, RIG_SCHEMA, "")
        except S.Invalid as exc:
            raise TeleprimError(f"{source}: {exc}") from None
        plane_axes = (v["plane_axes"][0], v["plane_axes"][1])
        values = {k: float(v[k]) for k in ("plate_height", "hole_radius", "hole_depth", "peg_radius")}
        problem = _value_problem(v["holes"], plane_axes, v["insert_axis"], **values)
        if problem:
            raise TeleprimError(f"{source}: {problem}")
        return cls(
            holes=v["holes"], plane_axes=plane_axes, insert_axis=v["insert_axis"], units=v["units"], **values
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Rig:
        """Load a rig from a JSON file.

        Raises
        ------
        TeleprimError
            If the file is missing, not a regular file, too large, unreadable, not JSON or
            not a valid rig; the message names the file.
        """
        from teleprim.inputs import read_json

        return cls.from_dict(read_json(path, "rig"), source=str(path))

    def to_dict(self) -> dict[str, Any]:
        """The JSON structure of the rig (plain Python types; integral values as ints)."""
        return {
            "units": self.units,
            "plane_axes": list(self.plane_axes),
            "insert_axis": self.insert_axis,
            "plate_height": _plain(self.plate_height),
            "hole_radius": _plain(self.hole_radius),
            "hole_depth": _plain(self.hole_depth),
            "peg_radius": _plain(self.peg_radius),
            "holes": [[_plain(a), _plain(b)] for a, b in self.holes],
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rig as JSON (indent 2, short lists on one line), atomically."""
        text = json.dumps(self.to_dict(), indent=2)
        # Put each flat list ([x, z] pairs, the axis names) on one line for readability.
        text = re.sub(
            r"\[\s*([^\[\]{}]*?)\s*\]",
            lambda m: "[" + ", ".join(p.strip() for p in m.group(1).split(",")) + "]",
            text,
        )
        write_text(path, text + "\n")


#: A model's unit when its recordings said none (``Primitive.units``' default, CSV and NPZ
#: demos): such a model is taken to be in its rig's unit, as it always was, and not checked.
UNITS_NOT_SAID = "as recorded"

#: Spellings of one length unit (compared case-insensitively); others compare as written.
_UNIT_SPELLINGS: dict[str, tuple[str, ...]] = {
    "m": ("m", "metre", "metres", "meter", "meters"),
    "cm": ("cm", "centimetre", "centimetres", "centimeter", "centimeters"),
    "mm": ("mm", "millimetre", "millimetres", "millimeter", "millimeters"),
}
_CANONICAL_UNIT = {s: unit for unit, spellings in _UNIT_SPELLINGS.items() for s in spellings}



def rig_label(path: str | os.PathLike[str] | None) -> str:
    """How a message names a command's rig: its file, or (None) teleprim synth's rig, the
    default of ``simulate``, ``study`` and ``sweep``."""
    return "teleprim synth's rig" if path is None else f"the rig {os.fspath(path)}"


def _canonical_unit(units: str) -> str:
    key = units.strip().casefold()
    return _CANONICAL_UNIT.get(key, key)


def check_units(units: str | None, rig: Rig, source: str = "the model", rig_source: str = "the rig") -> None:
    """Refuse a model (or demos) whose length unit is not the rig's.

    Every entry point that runs a model against a rig calls it (``simulate``, ``study``,
    ``sweep``, ``compare --rig``, the console, ``serve``): a model learned in metres would
    otherwise run on a millimetre rig without a word, its holes a thousand times too far.

    Parameters
    ----------
    units : str or None
        The model's :attr:`~teleprim.learning.model.Primitive.units` (or the demos' unit).
        None or :data:`UNITS_NOT_SAID`: the recordings said no unit; nothing is checked.
    rig : Rig
    source : str
        The model's file (or the demos'), named in the message.
    rig_source : str
        The rig, named in the message (:func:`rig_label`).

    Raises
    ------
    InputFileError
        One line naming both files and both units.
    """
    if units is None or units == UNITS_NOT_SAID:
        return
    if _canonical_unit(units) != _canonical_unit(rig.units):
        raise InputFileError(f"{source} is in {units}, {rig_source} in {rig.units}: "
                             f"learn it in {rig.units} or give a rig in {units}")


def _plain(v: float) -> int | float:
    v = float(v)
    return int(v) if v.is_integer() and abs(v) < 2**53 else v


@dataclass(frozen=True)
class PathReport:
    """Outcome of :func:`evaluate_path`.

    Attributes
    ----------
    holes_inserted : tuple of int
        Indices of the holes inserted, in the order they were first inserted.
    n_inserted : int
        Number of distinct holes inserted.
    missed_holes : tuple of int
        Indices of the holes never inserted, ascending.
    collisions : int
        Contact episodes: maximal runs of consecutive colliding evaluation points.
    collision_samples : int
        Path samples in contact; a sample also counts when the step from it to the next
        sample passes through the plate (caught by sub-sampling).
    max_penetration : float
        Deepest tip depth below the surface at a colliding point; 0 if none.
    min_clearance_margin : float
        Over the insertion samples, the smallest ``clearance - distance to the hole centre``;
        NaN if no hole was inserted.
    insert_times : tuple of float
        Time (``t`` if given, else the sample index) of the first insertion of each hole in
        ``holes_inserted``.
    """

    holes_inserted: tuple[int, ...]
    n_inserted: int
    missed_holes: tuple[int, ...]
    collisions: int
    collision_samples: int
    max_penetration: float
    min_clearance_margin: float
    insert_times: tuple[float, ...] = ()

    @property
    def success(self) -> bool:
        """All holes inserted and no contact."""
        return not self.missed_holes and self.collisions == 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict of plain Python types; NaN becomes None."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "holes_inserted": [int(h) for h in self.holes_inserted],
            "n_inserted": int(self.n_inserted),
            "missed_holes": [int(h) for h in self.missed_holes],
            "collisions": int(self.collisions),
            "collision_samples": int(self.collision_samples),
            "max_penetration": num(self.max_penetration),
            "min_clearance_margin": num(self.min_clearance_margin),
            "insert_times": [float(v) for v in self.insert_times],
        }


def _column(names: Sequence[str], axis: str, what: str) -> int:
    try:
        return list(names).index(axis)
    except ValueError:
        raise TeleprimError(
            f"path has no column {axis!r} for the rig's {what} (columns: {', '.join(names)})"
        ) from None


def _subsample(P: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert interior points into the path steps that reach below the surface.

    A step from above to below the surface is sub-sampled only on its part below the
    surface (from the crossing point on), where contact can happen; a step entirely below is
    sub-sampled uniformly. Linear interpolation between samples.

    Parameters
    ----------
    P : array, shape (n, 3)
        Plane coordinates a, b and the insert-axis coordinate, per sample.
    depth : array, shape (n,)
        Depth below the surface per sample (negative above).

    Returns
    -------
    points : array, shape (m, 3)
        Samples and interior points in path order.
    is_sample : array of bool, shape (m,)
        True for the original samples.
    sample_index : array of int, shape (m,)
        The sample each point follows (itself for samples).
    """
    n = P.shape[0]
    if n < 2:
        return P, np.ones(n, bool), np.arange(n)
    d0, d1 = depth[:-1], depth[1:]
    steps = np.flatnonzero((d0 > 0) | (d1 > 0))
    if steps.size == 0:
        return P, np.ones(n, bool), np.arange(n)
    a, b = d0[steps], d1[steps]
    # Fraction of the step at which the surface is crossed (0 or 1 if no crossing).
    with np.errstate(divide="ignore", invalid="ignore"):
        fc = np.where((a > 0) & (b > 0), 0.0, a / (a - b))
    fc = np.clip(np.nan_to_num(fc), 0.0, 1.0)
    # The part below the surface is [fc, 1] if the step goes down, [0, fc] if it goes up.
    lo = np.where(a > 0, 0.0, fc)
    hi = np.where(a > 0, np.where(b > 0, 1.0, fc), 1.0)
    k = np.arange(1, N_SUBSAMPLES + 1) / (N_SUBSAMPLES + 1)
    frac = lo[:, None] + (hi - lo)[:, None] * k[None, :]  # (n_steps, N_SUBSAMPLES)
    start, stop = P[steps], P[steps + 1]
    interior = start[:, None, :] + frac[..., None] * (stop - start)[:, None, :]
    key = np.concatenate([np.arange(n, dtype=float), (steps[:, None] + frac).ravel()])
    # Stable sort: a sample precedes interior points that coincide with it (frac 0).
    order = np.argsort(key, kind="stable")
    points = np.concatenate([P, interior.reshape(-1, 3)])[order]
    is_sample = np.concatenate([np.ones(n, bool), np.zeros(interior.shape[0] * N_SUBSAMPLES, bool)])
    sample_index = np.concatenate([np.arange(n), np.repeat(steps, N_SUBSAMPLES)])
    return points, is_sample[order], sample_index[order]


def evaluate_path(
    rig: Rig,
    names: Sequence[str],
    X: np.ndarray,
    t: np.ndarray | None = None,
    insert_depth: float = 5.0,
) -> PathReport:
    """Check a peg-tip path against the rig, kinematically.

    Below the surface (``X[:, insert] < plate_height``) the tip must be within the clearance
    ``hole_radius - peg_radius`` (planar distance) of a hole centre and no deeper than
    ``hole_depth``; any other point below the surface touches the plate, a hole wall or a hole
    bottom (a collision). A hole is inserted when the tip is at least ``insert_depth`` below
    the surface while within clearance of it. Steps between samples that reach below the
    surface are sub-sampled linearly, so a fast step through the plate is caught too.

    Parameters
    ----------
    rig : Rig
    names : sequence of str, length n_dofs
        Column names of ``X``; must include the rig's plane axes and insert axis.
    X : array, shape (n_samples, n_dofs)
        Tip positions, in the rig's units.
    t : array, shape (n_samples,), optional
        Sample times, used for ``insert_times``; sample indices if omitted.
    insert_depth : float
        Depth below the surface that counts as an insertion.

    Returns
    -------
    PathReport

    Raises
    ------
    TeleprimError
        If a rig axis is missing from ``names`` or the inputs' shapes disagree.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[None, :]
    names = [str(n) for n in names]
    if X.ndim != 2 or X.shape[1] != len(names):
        raise TeleprimError(f"path has {X.shape[-1]} columns but {len(names)} names")
    if X.shape[0] == 0:
        raise TeleprimError("path has no samples")
    if not np.all(np.isfinite(X)):
        raise TeleprimError("path holds non-finite values (NaN or inf)")
    if not (math.isfinite(insert_depth) and insert_depth >= 0):
        raise TeleprimError(f"insert_depth must be a non-negative number, got {insert_depth}")
    if t is not None:
        t = np.asarray(t, dtype=float)
        if t.shape != (X.shape[0],):
            raise TeleprimError(f"path has {X.shape[0]} samples but {t.size} times")
    ia = _column(names, rig.plane_axes[0], "plane axis")
    ib = _column(names, rig.plane_axes[1], "plane axis")
    iy = _column(names, rig.insert_axis, "insert axis")

    P = X[:, [ia, ib, iy]]
    depth_s = rig.plate_height - P[:, 2]
    points, is_sample, sample_index = _subsample(P, depth_s)
    depth = rig.plate_height - points[:, 2]
    # Planar distance of every point to every hole; the nearest hole is the one that matters.
    dist_all = np.linalg.norm(points[:, None, :2] - rig.holes[None, :, :], axis=2)
    nearest = np.argmin(dist_all, axis=1)
    dist = dist_all[np.arange(points.shape[0]), nearest]
    below = depth > 0
    in_hole = (dist <= rig.clearance) & (depth <= rig.hole_depth)
    colliding = below & ~in_hole

    # Episodes: rising edges of the colliding mask along the (sub-sampled) path.
    c = colliding.astype(np.int8)
    collisions = int(c[0] + np.count_nonzero(np.diff(c) == 1)) if c.size else 0
    collision_samples = int(np.unique(sample_index[colliding]).size)
    max_penetration = float(depth[colliding].max()) if collision_samples else 0.0

    # Insertions are judged on the recorded samples only: interpolation is never deeper.
    inserting = is_sample & in_hole & (depth >= insert_depth) & below
    idx = np.flatnonzero(inserting)
    hole_of = nearest[idx]
    holes_seen, first = np.unique(hole_of, return_index=True)
    order = np.argsort(first)
    holes_inserted = tuple(int(h) for h in holes_seen[order])
    first_samples = sample_index[idx[first[order]]]
    times = t[first_samples] if t is not None else first_samples.astype(float)
    missed = tuple(h for h in range(rig.n_holes) if h not in set(holes_inserted))
    margin = float(np.min(rig.clearance - dist[idx])) if idx.size else float("nan")
    return PathReport(
        holes_inserted=holes_inserted,
        n_inserted=len(holes_inserted),
        missed_holes=missed,
        collisions=collisions,
        collision_samples=collision_samples,
        max_penetration=max_penetration,
        min_clearance_margin=margin,
        insert_times=tuple(float(v) for v in times),
    )

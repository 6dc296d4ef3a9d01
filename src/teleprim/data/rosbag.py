"""Demonstrations from ROS 2 bags, read with ``rosbags`` (no ROS installation needed).

A bag is a rosbag2 folder (``metadata.yaml`` and its storage files) or a bare storage file,
``.db3`` (sqlite3) or ``.mcap``; :class:`rosbags.rosbag2.Reader` opens all three and the
messages are decoded with the :mod:`rosbags.typesys` typestore of the bag's ROS distribution
(the metadata's ``ros_distro``; Humble when the bag does not say). One topic is read:

- ``geometry_msgs/msg/PoseStamped``, ``PointStamped``, ``TransformStamped`` and
  ``tf2_msgs/msg/TFMessage``: the position, DOFs ``x, y, z``. Orientation is not a DOF of
  this project's models (a DMP per Cartesian axis) and is dropped. A transform is chosen by
  ``frame="PARENT/CHILD"`` (header ``frame_id`` / ``child_frame_id``); without it a topic
  that carries transforms of several frame pairs is refused, naming them.
- ``sensor_msgs/msg/JointState``: the named joints as DOFs (all of the first message's, or
  ``joints``, a subset by name), in the message's units (radians, or metres for prismatic
  joints).

Time is the header stamp (``time="receive"``: the bag's receive time), in seconds. A bag is
one demo, or several: split where consecutive samples are more than ``split_gap`` seconds
apart, or at every message of a marker topic (``split_topic``, any type, e.g.
``std_msgs/msg/Empty``); markers split by the bag's receive time, the order the bag is
written in. Positions are metres in a bag (REP 103); ``units="mm"`` converts them, and the
demo keeps the unit (:attr:`teleprim.data.demos.Demo.units`).

Samples are checked as the CSV loader checks rows (:func:`teleprim.data.demos.first_bad_row`):
a duplicate or out-of-order stamp is refused, naming the message. Every problem is one
:class:`~teleprim.errors.InputFileError` naming the bag.
"""

from __future__ import annotations

import math
import os
import sqlite3
import struct
from array import array
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from teleprim.data.demos import MIN_SAMPLES, Demo, first_bad_row
from teleprim.errors import ArgumentError, InputFileError, TeleprimError
from teleprim.inputs import check_input

#: File suffixes of bare rosbag2 storage files (rosbags' storage plugins).
BAG_SUFFIXES = (".db3", ".mcap")

#: Most samples kept from one bag (all its demos): the float arrays of 20 million samples of
#: 3 DOFs are 0.6 GB. Checked against the topic's message count before anything is decoded.
MAX_MESSAGES = 20_000_000

#: Positional units by name: the factor from the bag's metres (REP 103).
UNITS: dict[str, float] = {"m": 1.0, "mm": 1000.0}

#: Typestore used when the bag does not name its ROS distribution.
DEFAULT_DISTRO = "humble"

_POSITION_NAMES = ("x", "y", "z")


@dataclass(frozen=True)
class BagSelection:
    """What to read from a bag and how (``teleprim learn BAG --topic ...``'s options).

    Attributes
    ----------
    topic : str
        The topic holding the demonstration.
    frame : str or None
        ``"PARENT/CHILD"``: the transform to take from a TFMessage or TransformStamped topic.
    joints : tuple of str or None
        JointState: the joints to keep, in this order (default: the first message's).
    time : {"header", "receive"}
        The header stamp, or the time the bag recorded the message.
    split_gap : float or None
        Start a new demo where consecutive samples are more than this many seconds apart.
    split_topic : str or None
        Start a new demo at every message on this topic.
    units : {"m", "mm"}
        The demos' length unit (positions are metres in the bag).
    """

    topic: str | None = None
    frame: str | None = None
    joints: Sequence[str] | None = None
    time: str = "header"
    split_gap: float | None = None
    split_topic: str | None = None
    units: str = "m"

    def __post_init__(self) -> None:
        if self.topic is None:
            raise ArgumentError("topic: a ROS 2 bag needs the topic to read (e.g. /ee_pose)", "topic")
        if not isinstance(self.topic, str) or not self.topic:
            raise ArgumentError(f"topic must be a topic name, got {self.topic!r}", "topic")
        if self.frame is not None:
            parts = str(self.frame).split("/")
            if len(parts) != 2 or not all(parts):
                raise ArgumentError(f"frame must be PARENT/CHILD (two frame ids), got {self.frame!r}", "frame")
        if self.joints is not None:
            joints = tuple(str(j) for j in ([self.joints] if isinstance(self.joints, str) else self.joints))
            if not joints or not all(joints) or len(set(joints)) != len(joints):
                raise ArgumentError(f"joints must be distinct joint names, got {list(joints)}", "joints")
            object.__setattr__(self, "joints", joints)
        if self.time not in TIME_SOURCES:
            raise ArgumentError(f"time must be one of {', '.join(TIME_SOURCES)}, got {self.time!r}", "time")
        if self.units not in UNITS:
            raise ArgumentError(f"units must be one of {', '.join(UNITS)}, got {self.units!r}", "units")
        if self.split_gap is not None:
            gap = self.split_gap
            if isinstance(gap, bool) or not isinstance(gap, (int, float)) or not math.isfinite(gap) or gap <= 0:
                raise ArgumentError(f"split_gap must be a positive number of seconds, got {gap!r}", "split_gap")
            if self.split_topic is not None:
                raise ArgumentError("split_gap: a bag is split at gaps or at a marker topic (split_topic), "
                                    "not both", "split_gap")
        if self.split_topic is not None and (not isinstance(self.split_topic, str) or not self.split_topic):
            raise ArgumentError(f"split_topic must be a topic name, got {self.split_topic!r}", "split_topic")

    @property
    def frame_pair(self) -> tuple[str, str] | None:
        """``(parent, child)`` of :attr:`frame`, or None."""
        if self.frame is None:
            return None
        parent, child = self.frame.split("/")
        return parent, child


@dataclass(frozen=True)
class Sample:
    """What one message holds for the selection: its header stamp (ns), the frame pair it
    came from (transforms; None otherwise), its DOF names and their values."""

    stamp: int
    frames: tuple[str, str] | None
    names: tuple[str, ...]
    values: Sequence[float]


class Extractor(Protocol):
    """Turns one decoded message of a supported type into samples."""

    #: Whether the values are lengths in metres (converted by ``units``), not joint positions.
    cartesian: bool

    def samples(self, msg: Any, selection: BagSelection) -> Iterator[Sample]:
        """The samples ``msg`` holds for ``selection`` (none, one, or one per transform)."""
        ...


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _xyz(v: Any) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


class _PointOf:
    """A stamped message whose position is the field at ``path`` (``pose.position``)."""

    cartesian = True

    def __init__(self, *path: str) -> None:
        self.path = path

    def samples(self, msg: Any, selection: BagSelection) -> Iterator[Sample]:
        value = msg
        for name in self.path:
            value = getattr(value, name)
        yield Sample(_stamp(msg.header), None, _POSITION_NAMES, _xyz(value))


class _Transforms:
    """TransformStamped (one) or TFMessage (several): the translation of the chosen frames."""

    cartesian = True

    def __init__(self, several: bool) -> None:
        self.several = several

    def samples(self, msg: Any, selection: BagSelection) -> Iterator[Sample]:
        wanted = selection.frame_pair
        for tf in (msg.transforms if self.several else [msg]):
            frames = (str(tf.header.frame_id), str(tf.child_frame_id))
            if wanted is None or frames == wanted:
                yield Sample(_stamp(tf.header), frames, _POSITION_NAMES, _xyz(tf.transform.translation))


class _Joints:
    """JointState: the named joints' positions."""

    cartesian = False

    def samples(self, msg: Any, selection: BagSelection) -> Iterator[Sample]:
        names = tuple(str(n) for n in msg.name)
        position = np.asarray(msg.position, dtype=float)
        if position.shape != (len(names),):
            raise TeleprimError(f"a JointState with {len(names)} names and {position.size} positions")
        index = {n: i for i, n in enumerate(names)}
        wanted = selection.joints if selection.joints is not None else names
        missing = [j for j in wanted if j not in index]
        if missing:
            raise TeleprimError(f"a JointState without joint(s) {', '.join(missing)} (it has {', '.join(names)})")
        yield Sample(_stamp(msg.header), None, tuple(wanted), [float(position[index[j]]) for j in wanted])


#: The message types a demo can be read from, by ROS 2 type name.
EXTRACTORS: dict[str, Extractor] = {
    "geometry_msgs/msg/PoseStamped": _PointOf("pose", "position"),
    "geometry_msgs/msg/PointStamped": _PointOf("point"),
    "geometry_msgs/msg/TransformStamped": _Transforms(several=False),
    "tf2_msgs/msg/TFMessage": _Transforms(several=True),
    "sensor_msgs/msg/JointState": _Joints(),
}

#: Where a sample's time comes from: ``f(sample, receive_time_ns) -> ns``.
TIME_SOURCES: dict[str, Callable[[Sample, int], int]] = {
    "header": lambda sample, received: sample.stamp,
    "receive": lambda sample, received: received,
}


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a ROS 2 bag: a folder with ``metadata.yaml``, or a file whose
    suffix is a rosbag2 storage's (``.db3``, ``.mcap``)."""
    p = Path(path)
    if p.suffix.lower() in BAG_SUFFIXES:
        return True
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _bag_files(path: Path) -> list[Path]:
    """A bag folder's metadata and storage files (the file itself for a bare storage file)."""
    if not path.is_dir():
        return [path]
    return [child for child in sorted(path.iterdir())
            if child.name == "metadata.yaml" or child.suffix.lower() in BAG_SUFFIXES]


def input_files(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """The paths, each bag folder followed by its metadata and storage files, so that an
    output is never written over one of them (:func:`teleprim.io.check_outputs`)."""
    out: list[Path] = []
    for p in map(Path, paths):
        out.append(p)
        if p.is_dir() and is_bag(p):
            out += _bag_files(p)
    return out


def _check_files(path: Path) -> None:
    """The size limits and file checks of :mod:`teleprim.inputs`, on every file of the bag."""
    for file in _bag_files(path):
        check_input(file, "bag metadata" if file.name == "metadata.yaml" else "bag")


def _typestore(distro: str | None):
    from rosbags.typesys import Stores, get_typestore

    try:
        store = Stores(f"ros2_{(distro or DEFAULT_DISTRO).lower()}")
    except ValueError:
        store = Stores(f"ros2_{DEFAULT_DISTRO}")  # a distribution newer than rosbags knows
    return get_typestore(store)


def _topics(reader) -> str:
    return ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(reader.topics.items())) or "none"


def _read_errors() -> tuple[type[BaseException], ...]:
    import apsw  # rosbags' sqlite3 storage reads through apsw
    from rosbags.rosbag2 import ReaderError

    # What a damaged bag raises from rosbags and the libraries under it: its own ReaderError,
    # apsw's and sqlite3's for a cut .db3, struct/EOF/value errors for a cut MCAP record or
    # CDR payload.
    return (ReaderError, apsw.Error, sqlite3.Error, struct.error, EOFError, ValueError, KeyError,
            IndexError, AssertionError, UnicodeDecodeError)


class _Series:
    """Samples of one frame pair, kept compactly (``array``) while the bag streams by."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.times = array("q")
        self.received = array("q")
        self.values = array("d")

    def add(self, time_ns: int, received: int, values: Sequence[float]) -> None:
        self.times.append(time_ns)
        self.received.append(received)
        self.values.extend(values)

    def __len__(self) -> int:
        return len(self.times)


def _collect(path: Path, selection: BagSelection) -> tuple[_Series, array, Extractor]:
    """Stream the topic's messages (and the markers') out of the bag."""
    from rosbags.rosbag2 import Reader
    from rosbags.serde import SerdeError

    errors = _read_errors()
    topic = selection.topic
    try:
        with Reader(path) as reader:
            topics = reader.topics
            if topic not in topics:
                raise InputFileError(f"{path}: no topic {topic}; the bag has {_topics(reader)}")
            info = topics[topic]
            extractor = EXTRACTORS.get(info.msgtype or "")
            if extractor is None:
                raise InputFileError(f"{path}: {topic} has type {info.msgtype}, not one a demo is read from "
                                     f"({', '.join(EXTRACTORS)})")
            if not extractor.cartesian and UNITS[selection.units] != 1.0:
                raise InputFileError(f"{path}: {topic} holds joint positions (radians or metres per joint); "
                                     f"units {selection.units!r} converts lengths in metres, give units 'm'")
            if info.msgcount > MAX_MESSAGES:
                raise InputFileError(f"{path}: {topic} has {info.msgcount} messages, more than {MAX_MESSAGES}")
            connections = list(info.connections)
            if selection.split_topic is not None:
                if selection.split_topic not in topics:
                    raise InputFileError(f"{path}: no marker topic {selection.split_topic}; the bag has "
                                         f"{_topics(reader)}")
                markers_from = {c.id for c in topics[selection.split_topic].connections}
                connections += topics[selection.split_topic].connections
            else:
                markers_from = set()
            store = _typestore(reader.ros_distro)
            when = TIME_SOURCES[selection.time]
            series: dict[tuple[str, str] | None, _Series] = {}
            markers = array("q")
            count = 0  # the topic's messages so far (markers not counted)
            for conn, received, raw in reader.messages(connections=connections):
                if conn.id in markers_from:
                    markers.append(received)
                    continue
                count += 1
                try:
                    msg = store.deserialize_cdr(raw, conn.msgtype)
                except SerdeError as exc:
                    raise InputFileError(f"{path}: {topic} message {count}: not a valid {conn.msgtype} "
                                         f"({' '.join(str(exc).split())})") from None
                try:
                    for sample in extractor.samples(msg, selection):
                        kept = series.get(sample.frames)
                        if kept is None:
                            kept = series[sample.frames] = _Series(sample.names)
                        elif sample.names != kept.names:
                            raise TeleprimError(f"names {', '.join(sample.names)} differ from the first "
                                                f"message's {', '.join(kept.names)}")
                        kept.add(when(sample, received), received, sample.values)
                except TeleprimError as exc:
                    raise InputFileError(f"{path}: {topic} message {count}: {exc}") from None
    except TeleprimError:
        raise
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such bag") from None
    except PermissionError:
        raise InputFileError(f"{path}: cannot read (permission denied)") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except errors as exc:
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise InputFileError(f"{path}: not a readable ROS 2 bag, truncated or damaged ({text})") from None
    return _one_series(path, topic, series, selection), markers, extractor


def _one_series(path: Path, topic: str, series: Mapping[tuple[str, str] | None, _Series],
                selection: BagSelection) -> _Series:
    if not series:
        frames = f" with frames {selection.frame}" if selection.frame else ""
        raise InputFileError(f"{path}: {topic} has no message{frames}")
    if len(series) > 1:
        pairs = ", ".join(f"{a}/{b}" for a, b in series if a is not None)  # type: ignore[misc]
        raise InputFileError(f"{path}: {topic} carries transforms of several frames ({pairs}); "
                             f"choose one with frame PARENT/CHILD")
    return next(iter(series.values()))


def _segments(series: _Series, markers: array, selection: BagSelection) -> list[np.ndarray]:
    """The rows of each demo: split at gaps, or at markers (by receive time), or whole."""
    n = len(series)
    if selection.split_gap is not None:
        t = np.frombuffer(series.times, dtype=np.int64)
        cuts = np.flatnonzero(np.diff(t) > round(selection.split_gap * 1e9)) + 1
    elif selection.split_topic is not None:
        received = np.frombuffer(series.received, dtype=np.int64)
        # A sample received at a marker's time or later belongs to the demo after it.
        cuts = np.searchsorted(received, np.frombuffer(markers, dtype=np.int64), side="left")
    else:
        cuts = np.array([], dtype=np.int64)
    bounds = np.unique(np.concatenate([[0], cuts, [n]]))
    # Markers before the first sample or after the last (or two in a row) cut nothing.
    return [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def load_bag(path: str | os.PathLike[str], selection: BagSelection | None = None, **options: Any) -> list[Demo]:
    """Read the demonstrations a ROS 2 bag holds on one topic.

    Parameters
    ----------
    path : path-like
        A rosbag2 folder (with ``metadata.yaml``), or a ``.db3`` or ``.mcap`` file.
    selection : BagSelection, optional
        What to read; or give its fields as keyword arguments (``topic="/ee_pose"``).

    Returns
    -------
    list of Demo
        One per demo of the bag (one unless split), ``t`` (n,) in seconds, ``X`` (n, D) in
        ``selection.units`` (positions) or the joints' units, ``source`` ``BAG:TOPIC`` (with
        ``#k`` when split), ``units`` set for positions.

    Raises
    ------
    InputFileError
        Naming the bag: not a bag, unreadable, truncated or damaged; no such topic (the
        message lists the topics it has); a type no demo is read from; transforms of several
        frames without ``frame``; a demo with too few samples or a stamp that does not
        increase.
    """
    if selection is None:
        selection = BagSelection(**options)
    elif options:
        raise ArgumentError(f"{', '.join(options)}: give a selection or its fields, not both", next(iter(options)))
    path = Path(path)
    _check_files(path)
    series, markers, extractor = _collect(path, selection)
    scale = UNITS[selection.units] if extractor.cartesian else 1.0
    names = series.names
    times = np.frombuffer(series.times, dtype=np.int64)
    values = np.frombuffer(series.values, dtype=float).reshape(len(series), len(names))
    units = selection.units if extractor.cartesian else None
    segments = _segments(series, markers, selection)
    demos = []
    for k, rows in enumerate(segments):
        source = f"{path}:{selection.topic}" + (f"#{k}" if len(segments) > 1 else "")
        t = times[rows] / 1e9  # one rounding from integer nanoseconds
        X = values[rows] * scale
        if t.size < MIN_SAMPLES:
            raise InputFileError(f"{source}: {t.size} messages, at least {MIN_SAMPLES} are needed")
        problem = first_bad_row(t, X, names)
        if problem is not None:
            row, reason = problem
            hint = " (time=receive uses the bag's receive times)" if selection.time == "header" else ""
            raise InputFileError(f"{source}: {reason} at message {row + 1} (t = {t[row]:.9f} s){hint}")
        demos.append(Demo(t=t, X=X, names=names, source=source, units=units))
    return demos

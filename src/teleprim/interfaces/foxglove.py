"""Runs that Foxglove opens: MCAP files and a live WebSocket server (foxglove-sdk).

Both write the same channels, through one :class:`foxglove.Context` each (so that two
recordings in one process never share channels):

========================  ===========================  ======================================
topic                     schema (encoding)            what
========================  ===========================  ======================================
``/teleprim/scene``       ``foxglove.SceneUpdate``     the plate (a cube), one cylinder per
                          (protobuf)                   hole (entities ``hole_<i>``) and the
                                                       peg (frame ``peg``, frame-locked);
                                                       logged once, at the first time
``/tf``                   ``foxglove.FrameTransform``  ``world`` -> ``peg``: the peg's tip,
                          (protobuf)                   every row
``/teleprim/peg_pose``    ``foxglove.PoseInFrame``     the same pose in ``world``
``/teleprim/clock``       JSON Schema (json)           ``s`` (the agent's clock, null without
                                                       an agent), ``autonomous``
``/teleprim/force``       JSON Schema (json)           ``force``: contact force, N
``/teleprim/v_operator``  JSON Schema (json)           one number per DOF, named as the
``/teleprim/v_agent``                                  model's DOFs, in model units/s: the
``/teleprim/velocity``                                 operator's and agent's commands, and
                                                       the merged one sent (Eq. 3)
========================  ===========================  ======================================

The scalar quantities are JSON objects with a JSON Schema rather than a well-known schema:
Foxglove has no well-known scalar, its Plot panel plots any numeric field of a JSON message
(``/teleprim/v_agent.y``), and the DOF names and units stay RUN.csv's (``foxglove.Vector3``
would rename the DOFs ``x, y, z`` in a fixed order and hold exactly three).

**Units and axes of the 3-D scene.** Foxglove's scene is in metres: the rig's and the
model's millimetres (``rig.units``; metres and centimetres are known too) are converted.
``world``'s x and y are the rig's plane axes and its z the insertion axis, so the plate
lies flat in Foxglove's default view and the peg is inserted downwards.

Log time = publish time = the run's ``t`` (seconds from the start of the run, as
nanoseconds), every row of the run (no decimation).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teleprim import io as tio
from teleprim.errors import OutputError, TeleprimError
from teleprim.sharing.loop import SessionResult
from teleprim.task.rig import Rig

#: Metres per unit of a rig's length unit (``Rig.units``), for Foxglove's metric scene.
METRES_PER_UNIT: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

#: The channels' topics.
SCENE_TOPIC = "/teleprim/scene"
TF_TOPIC = "/tf"
POSE_TOPIC = "/teleprim/peg_pose"
CLOCK_TOPIC = "/teleprim/clock"
FORCE_TOPIC = "/teleprim/force"
VELOCITY_TOPICS = {"v_operator": "/teleprim/v_operator", "v_agent": "/teleprim/v_agent",
                   "velocity": "/teleprim/velocity"}

#: The fixed frame and the peg's.
WORLD_FRAME, PEG_FRAME = "world", "peg"

#: Length of the drawn peg above its tip, in rig units (the MuJoCo slave's default peg).
PEG_LENGTH = 40.0


def _scale(rig: Rig) -> float:
    try:
        return METRES_PER_UNIT[rig.units]
    except KeyError:
        raise TeleprimError(f"rig: units {rig.units!r}: Foxglove's scene is in metres and only "
                            f"{', '.join(METRES_PER_UNIT)} are converted") from None


def _timestamp(t: float):
    from foxglove.messages import Timestamp

    ns = int(round(t * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


class _World:
    """The rig's axes and units as Foxglove's: ``world = (plane a, plane b, insert)`` in m."""

    def __init__(self, rig: Rig, names: Sequence[str]) -> None:
        axes = (*rig.plane_axes, rig.insert_axis)
        missing = [a for a in axes if a not in names]
        if missing:
            raise TeleprimError(f"rig: axes {', '.join(missing)} are not DOFs of the run ({', '.join(names)})")
        self.index = [list(names).index(a) for a in axes]
        self.scale = _scale(rig)

    def point(self, position: np.ndarray) -> tuple[float, float, float]:
        p = np.asarray(position, dtype=float)[self.index] * self.scale
        return float(p[0]), float(p[1]), float(p[2])


def _velocity_schema(names: Sequence[str]) -> dict[str, Any]:
    return {"type": "object", "title": "teleprim.Velocity",
            "properties": {n: {"type": "number"} for n in names}, "required": list(names)}


CLOCK_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "teleprim.Clock",
    "properties": {"s": {"type": ["number", "null"]}, "autonomous": {"type": "boolean"}},
}
FORCE_SCHEMA: dict[str, Any] = {"type": "object", "title": "teleprim.ContactForce",
                                "properties": {"force": {"type": "number"}}}


def scene_update(rig: Rig, t: float = 0.0):
    """The plate, its holes and the peg as one ``foxglove.SceneUpdate``.

    Foxglove has no boolean geometry: the plate is a solid cube and each hole a dark cylinder
    of the bore's radius and depth drawn over it (slightly taller, so it shows on the top).

    Returns
    -------
    foxglove.messages.SceneUpdate
        ``1 + n_holes + 1`` entities: ``plate``, ``hole_<i>``, ``peg``.
    """
    from foxglove.messages import (
        Color,
        CubePrimitive,
        CylinderPrimitive,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Vector3,
    )

    k = _scale(rig)
    stamp = _timestamp(t)
    level = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    from teleprim.sim.mujoco.slave import plate_boxes

    # The simulated plate's outer box: the bounding box of the boxes MuJoCo's plate is made of.
    boxes = plate_boxes(rig)
    lo = np.min([c - h for c, h, _ in boxes], axis=0)
    hi = np.max([c + h for c, h, _ in boxes], axis=0)
    H = rig.holes
    top, bottom = rig.plate_height, float(lo[2])
    centre = Vector3(x=(lo[0] + hi[0]) / 2 * k, y=(lo[1] + hi[1]) / 2 * k, z=(top + bottom) / 2 * k)
    plate = SceneEntity(
        timestamp=stamp, frame_id=WORLD_FRAME, id="plate",
        cubes=[CubePrimitive(pose=Pose(position=centre, orientation=level),
                             size=Vector3(x=(hi[0] - lo[0]) * k, y=(hi[1] - lo[1]) * k, z=(top - bottom) * k),
                             color=Color(r=0.7, g=0.72, b=0.75, a=1.0))])
    depth = rig.hole_depth * 1.001  # just above the plate's top face: visible, not z-fighting
    holes = [
        SceneEntity(
            timestamp=stamp, frame_id=WORLD_FRAME, id=f"hole_{i}",
            cylinders=[CylinderPrimitive(
                pose=Pose(position=Vector3(x=a * k, y=b * k, z=(top - rig.hole_depth / 2) * k), orientation=level),
                size=Vector3(x=2 * rig.hole_radius * k, y=2 * rig.hole_radius * k, z=depth * k),
                bottom_scale=1.0, top_scale=1.0, color=Color(r=0.1, g=0.1, b=0.12, a=1.0))])
        for i, (a, b) in enumerate(H)
    ]
    peg = SceneEntity(
        timestamp=stamp, frame_id=PEG_FRAME, id="peg", frame_locked=True,
        cylinders=[CylinderPrimitive(
            pose=Pose(position=Vector3(x=0.0, y=0.0, z=PEG_LENGTH / 2 * k), orientation=level),
            size=Vector3(x=2 * rig.peg_radius * k, y=2 * rig.peg_radius * k, z=PEG_LENGTH * k),
            bottom_scale=1.0, top_scale=1.0, color=Color(r=0.85, g=0.45, b=0.1, a=1.0))])
    return SceneUpdate(entities=[plate, *holes, peg])


class _Channels:
    """The run's channels in one context, and one row logged to all of them."""

    def __init__(self, context, rig: Rig, names: Sequence[str]) -> None:
        import foxglove
        from foxglove.channels import FrameTransformChannel, PoseInFrameChannel, SceneUpdateChannel

        self.rig = rig
        self.names = tuple(names)
        self.world = _World(rig, names)
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self.tf = FrameTransformChannel(TF_TOPIC, context=context)
        self.pose = PoseInFrameChannel(POSE_TOPIC, context=context)
        self.clock = foxglove.Channel(CLOCK_TOPIC, schema=CLOCK_SCHEMA, message_encoding="json", context=context)
        self.force = foxglove.Channel(FORCE_TOPIC, schema=FORCE_SCHEMA, message_encoding="json", context=context)
        schema = _velocity_schema(self.names)
        self.velocity = {key: foxglove.Channel(topic, schema=schema, message_encoding="json", context=context)
                         for key, topic in VELOCITY_TOPICS.items()}

    def log_scene(self, t: float) -> None:
        self.scene.log(scene_update(self.rig, t), log_time=int(round(t * 1e9)))

    def log(self, t: float, position: np.ndarray, s: float, autonomous: bool, force: float,
            velocities: dict[str, np.ndarray]) -> None:
        from foxglove.messages import FrameTransform, Pose, PoseInFrame, Quaternion, Vector3

        ns = int(round(t * 1e9))
        stamp = _timestamp(t)
        x, y, z = self.world.point(position)
        level = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=PEG_FRAME,
                                   translation=Vector3(x=x, y=y, z=z), rotation=level), log_time=ns)
        self.pose.log(PoseInFrame(timestamp=stamp, frame_id=WORLD_FRAME,
                                  pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=level)), log_time=ns)
        self.clock.log({"s": float(s) if math.isfinite(s) else None, "autonomous": bool(autonomous)}, log_time=ns)
        self.force.log({"force": float(force)}, log_time=ns)
        for key, channel in self.velocity.items():
            v = velocities[key]
            channel.log({n: float(v[j]) for j, n in enumerate(self.names)}, log_time=ns)


def merged_command(result: SessionResult) -> np.ndarray:
    """The command the run sent the slave each cycle (Eq. 3), from its record.

    ``v_operator`` is already the operator's share (``gamma * clip(v)``); the agent's share
    is ``1 - gamma`` on every axis but the operator's (all of them while autonomous).

    Returns
    -------
    array, shape (n, n_dofs)
    """
    driven = result.settings.get("operator_axes") or []
    gamma = np.array([1.0 if n in driven else 0.0 for n in result.names])
    rest = np.where(np.asarray(result.autonomous, bool)[:, None], 1.0, 1.0 - gamma[None, :])
    return result.v_operator + rest * result.v_agent


#: The logger foxglove-sdk reports a sink's failed writes on (its ``log`` calls do not raise).
SDK_SINK_LOGGER = "foxglove.log_sink_set"


class _SinkFailures(logging.Filter):
    """While a file is written: keeps the first MCAP write failure foxglove-sdk reports and
    drops the rest (one warning per message logged after it, the whole run's worth). Other
    sinks' warnings (a live server's clients) pass."""

    def __init__(self) -> None:
        super().__init__()
        self.first: str | None = None

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if "McapError" not in text:
            return True
        if self.first is None:
            code = re.search(r"Os \{ code: (\d+)", text)  # an OS error: its errno's own words
            self.first = os.strerror(int(code.group(1))) if code else text
        return False

    def __enter__(self) -> _SinkFailures:
        logging.getLogger(SDK_SINK_LOGGER).addFilter(self)
        return self

    def __exit__(self, *exc: object) -> None:
        logging.getLogger(SDK_SINK_LOGGER).removeFilter(self)


def _stream_mcap(file: Path, result: SessionResult, rig: Rig, target: Path) -> None:
    """Write the run at ``file``, row by row: foxglove-sdk's writer compresses each chunk and
    writes it to the file as it fills, so the file is never built in memory."""
    import foxglove

    velocity = merged_command(result)
    context = foxglove.Context()
    channels = _Channels(context, rig, result.names)
    with _SinkFailures() as failures:
        try:
            writer = foxglove.open_mcap(file, allow_overwrite=True, context=context)
        except RuntimeError as exc:  # foxglove-sdk's FoxgloveError
            raise OutputError(f"{target}: cannot write ({str(exc).removeprefix('FoxgloveError: ')})") from None
        try:
            t = result.t
            channels.log_scene(float(t[0]) if t.size else 0.0)
            for i in range(t.size):
                channels.log(float(t[i]), result.X[i], float(result.s[i]), bool(result.autonomous[i]),
                             float(result.force[i]), {"v_operator": result.v_operator[i],
                                                      "v_agent": result.v_agent[i], "velocity": velocity[i]})
        except BaseException:
            with contextlib.suppress(RuntimeError):
                writer.close()
            raise
        try:
            writer.close()  # where a failed write (a full disk) surfaces
        except RuntimeError as exc:
            why = failures.first or str(exc).removeprefix("FoxgloveError: ")
            raise OutputError(f"{target}: cannot write ({why}); nothing was changed") from None
        if failures.first is not None:
            raise OutputError(f"{target}: cannot write ({failures.first}); nothing was changed")


def mcap_writer(result: SessionResult, rig: Rig, target: str | os.PathLike[str]) -> tio.Writer:
    """The run as an MCAP file (the channels of this module) for :func:`teleprim.io.write_all`,
    which stages it beside ``target`` and renames it into place with the command's other
    outputs, all or none.

    Parameters
    ----------
    result : SessionResult
        The run (see :func:`write_mcap`).
    rig : Rig
    target : path-like
        The file it becomes, named in messages.

    Returns
    -------
    callable
        ``writer(temporary_path)``: streams the file there; raises :class:`OutputError` if a
        write fails.
    """
    _World(rig, result.names)  # refuse a rig of other axes now, before any file is staged
    _scale(rig)
    return lambda file: _stream_mcap(file, result, rig, Path(target))


def write_mcap(path: str | os.PathLike[str], result: SessionResult, rig: Rig, model: Any = None) -> None:
    """Write a run as an MCAP file that Foxglove opens, atomically (:mod:`teleprim.io`).

    The file is streamed into a temporary file beside ``path`` and renamed over it when
    complete: a failed write leaves neither ``path`` (any earlier file there is kept) nor a
    temporary file.

    Parameters
    ----------
    path : path-like
        The file; refused if it is a directory, special file or symbolic link.
    result : SessionResult
        The run (``t`` (n,), ``X`` (n, n_dofs), ``s``, ``force``, ``v_operator``,
        ``v_agent`` (n, n_dofs)).
    rig : Rig
        The plate and holes, in the run's units.
    model : Primitive, optional
        Its DOF names must be the run's (checked).
    """
    if model is not None and tuple(model.names) != tuple(result.names):
        raise TeleprimError(f"{path}: the model's DOFs {', '.join(model.names)} are not the run's "
                            f"{', '.join(result.names)}")
    tio.write_all([(path, mcap_writer(result, rig, path))])


class FoxgloveLive:
    """Serves a live run on Foxglove's WebSocket protocol (``foxglove.start_server``).

    Open Foxglove, "Open connection", ``ws://127.0.0.1:PORT``. The scene is logged when
    the server starts and again whenever a client subscribes to it, so a client that
    connects later sees the plate too.

    Parameters
    ----------
    rig : Rig
    names : sequence of str
        The DOF names, the order of every vector given to :meth:`log`.
    host : str
    port : int
        0 picks a free port (:attr:`port` tells which).
    """

    def __init__(self, rig: Rig, names: Sequence[str], host: str = "127.0.0.1", port: int = 8765) -> None:
        import foxglove

        self.context = foxglove.Context()
        self.channels = _Channels(self.context, rig, names)
        self._t = 0.0
        live = self

        class _Listener(foxglove.ServerListener):
            def on_subscribe(self, client, channel) -> None:
                if channel.topic == SCENE_TOPIC:
                    live.channels.log_scene(live._t)

        try:
            self.server: foxglove.WebSocketServer | None = foxglove.start_server(
                name="teleprim", host=host, port=port, context=self.context, server_listener=_Listener())
        except RuntimeError as exc:  # foxglove-sdk's FoxgloveError: a port in use, a bad host
            text = " ".join(str(exc).split()).removeprefix("FoxgloveError: ")
            raise TeleprimError(f"foxglove port {port} on {host}: {text}") from None
        self.channels.log_scene(0.0)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        if self.server is None:
            raise TeleprimError("the Foxglove server is stopped")
        return int(self.server.port)

    def log(self, t: float, position: Sequence[float], s: float, force: float, v_operator: Sequence[float],
            v_agent: Sequence[float], velocity: Sequence[float], autonomous: bool = False) -> None:
        """Log one control cycle.

        Parameters
        ----------
        t : float
            Seconds since the run began (the log time).
        position : array, shape (n_dofs,)
            The slave's position, model units.
        s : float
            The agent's clock (NaN without an agent: logged as null).
        force : float
            Contact force, N.
        v_operator, v_agent, velocity : array, shape (n_dofs,)
            The operator's and the agent's commands and the merged one, model units/s.
        autonomous : bool
        """
        self._t = float(t)
        self.channels.log(self._t, np.asarray(position, float), float(s), autonomous, float(force),
                          {"v_operator": np.asarray(v_operator, float), "v_agent": np.asarray(v_agent, float),
                           "velocity": np.asarray(velocity, float)})

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self.server = self.server, None
        if server is not None:
            server.stop()

    def __enter__(self) -> FoxgloveLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

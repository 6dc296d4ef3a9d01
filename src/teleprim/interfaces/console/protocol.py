"""The console's websocket messages: their schemas, their validation and what is dropped.

Every frame a client sends is a JSON object of at most :data:`MAX_MESSAGE_BYTES` bytes
whose ``type`` selects a schema in :data:`MESSAGE_TYPES` (console_protocol.md's table).
:meth:`Protocol.parse` turns a frame into a checked message or raises :class:`Dropped`
with the reason it is refused; :class:`DropCounter` counts the refusals by reason, and
:class:`Handlers` dispatches a checked message by its type to the handler registered for
it (a dict, not an if-chain). Nothing here touches the network or the session.

What is refused, and why:

- frames over 4 KiB (``oversized``; a control message is a few hundred bytes, and a
  flood of large frames would cost the loop's GIL time), binary frames (``binary``);
- text that is not JSON (``malformed``), including the ``NaN``, ``Infinity`` and
  ``-Infinity`` tokens Python's parser accepts by default, and numbers that overflow a
  float (``1e400`` parses as ``inf``): every number must be finite (``non-finite``);
- a JSON value that is not an object (``not-object``), without a known ``type``
  (``unknown-type``), or whose fields do not fit the type's schema (``invalid``: axes that
  are not the session's DOF names, gamma outside [0, 1], an unknown mode or action);
- a control message from a watcher (``watcher``: watchers are read-only).

Unknown top-level fields are dropped (a newer page may send more); unknown keys inside a
field (an axis the session does not have) are refused.
"""

from __future__ import annotations

import json
import math
import re
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from teleprim import schema as S
from teleprim.errors import TeleprimError

#: The protocol's version, sent in the ``hello`` message.
PROTOCOL_VERSION = 1
#: Largest frame accepted, in bytes of UTF-8.
MAX_MESSAGE_BYTES = 4096
#: Largest magnitude of a commanded velocity (units/s): far beyond any velocity limit (the
#: loop clips to its own), small enough that no arithmetic on it can overflow.
MAX_VELOCITY = 1e6
#: Largest sequence number or client time (ms) accepted: exact in a float64.
MAX_COUNTER = 2**53
#: Study subjects become folder names (``study-<subject>``): letters, digits, ``-``, ``_``.
SUBJECT = re.compile(r"[A-Za-z0-9_-]{1,64}")

#: The reasons a frame is dropped, in the order they are checked.
REASONS = ("binary", "oversized", "malformed", "non-finite", "not-object", "unknown-type", "invalid",
           "watcher", "refused")

#: The roles a connection can have.
OPERATOR, WATCHER = "operator", "watcher"


class Dropped(TeleprimError):
    """A frame refused by the protocol; ``reason`` is one of :data:`REASONS`.

    Parameters
    ----------
    reason : str
        Why (:data:`REASONS`).
    message : str
        One line for the client's ``error`` reply.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class MessageType:
    """One client -> server message type: its fields and who may send it.

    Parameters
    ----------
    name : str
        The ``type`` value.
    fields : Callable
        ``fields(names) -> {field: schema.Field}`` for a session with DOF ``names``.
    operator_only : bool
        Refused (``watcher``) from a watcher.
    check : Callable or None
        A check across fields after the schema's, ``check(message) -> problem or None``.
    """

    name: str
    fields: Callable[[tuple[str, ...]], dict[str, S.Field]]
    operator_only: bool = True
    check: Callable[[dict[str, Any]], str | None] | None = None


def _axis_map(names: tuple[str, ...], spec: Any) -> S.Object:
    """An object keyed by DOF names (each optional), every value fitting ``spec``."""
    return S.Object({n: S.Field(spec, required=False) for n in names})


def _choice(values: Sequence[str]) -> S.String:
    return S.String(choices=tuple(values))


def _modes() -> tuple[str, ...]:
    from teleprim.sharing.loop import MODES

    return tuple(MODES)


def _kinds() -> tuple[str, ...]:
    from teleprim.dmp.phase import KINDS

    return KINDS


def _study_limits() -> tuple[int, tuple[str, ...]]:
    from teleprim.evaluation.study import MAX_TRIALS, STUDY_MODES

    return MAX_TRIALS, STUDY_MODES


def _max_components() -> int:
    from teleprim.numerics.gmm import MAX_COMPONENTS

    return MAX_COMPONENTS


def _study_fields(names: tuple[str, ...]) -> dict[str, S.Field]:
    max_trials, modes = _study_limits()
    return {"action": S.Field(_choice(("start", "next", "abort"))),
            "subject": S.Field(S.String(max_len=64, nonempty=True), required=False),
            "trials": S.Field(S.Number(1, max_trials, integer=True), required=False),
            "modes": S.Field(S.Array(_choice(modes), min_len=1, max_len=len(modes)), required=False)}


def _study_check(message: dict[str, Any]) -> str | None:
    if message["action"] != "start":
        return None
    subject = message.get("subject")
    if subject is None:
        return "study start needs subject"
    if not SUBJECT.fullmatch(subject):
        return "subject must be 1 to 64 letters, digits, '-' or '_'"
    modes = message.get("modes", ())
    if len(set(modes)) != len(modes):
        return "modes must not repeat"
    return None


_COUNTER = S.Number(0, MAX_COUNTER)
_ACTIONS = {"trial": ("start", "stop", "reset"), "record": ("start", "stop", "discard")}

#: The client -> server messages by ``type`` (console_protocol.md).
MESSAGE_TYPES: dict[str, MessageType] = {m.name: m for m in (
    MessageType("command", lambda names: {
        "v": S.Field(_axis_map(names, S.Number(-MAX_VELOCITY, MAX_VELOCITY))),
        "seq": S.Field(S.Number(0, MAX_COUNTER, integer=True), required=False),
        "sent": S.Field(_COUNTER, required=False)}),
    MessageType("mode", lambda names: {"mode": S.Field(_choice(_modes()))}),
    MessageType("authority", lambda names: {"gamma": S.Field(_axis_map(names, S.Number(0.0, 1.0)))}),
    MessageType("autonomy", lambda names: {"on": S.Field(S.Boolean())}),
    MessageType("trial", lambda names: {"action": S.Field(_choice(_ACTIONS["trial"]))}),
    MessageType("record", lambda names: {"action": S.Field(_choice(_ACTIONS["record"]))}),
    MessageType("learn", lambda names: {
        "kind": S.Field(_choice(_kinds()), required=False),
        "components": S.Field(S.Number(1, _max_components(), integer=True), required=False)}),
    MessageType("study", _study_fields, check=_study_check),
    MessageType("ping", lambda names: {"t": S.Field(_COUNTER, required=False)}, operator_only=False),
)}


def _refuse_constant(token: str) -> float:
    raise Dropped("non-finite", f"{token} is not a finite number")


def _all_finite(value: Any) -> bool:
    """Every number in a parsed JSON value is finite (as a float)."""
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_all_finite(v) for v in value)
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, int) and not isinstance(value, bool):
        return abs(value) <= 1e308  # an integer beyond float range overflows any arithmetic
    return True


class Protocol:
    """Parses and checks the frames of a session with DOF ``names``.

    Parameters
    ----------
    names : sequence of str
        The session's DOF names, in the order of its vectors (shape (n_dofs,)).
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self._specs = {t: S.Object(m.fields(self.names)) for t, m in MESSAGE_TYPES.items()}

    def parse(self, frame: str | bytes, role: str = OPERATOR) -> dict[str, Any]:
        """The checked message of a text frame, with only its type's known fields.

        Parameters
        ----------
        frame : str or bytes
            The frame as received (bytes: a binary frame, always refused).
        role : str
            ``operator`` or ``watcher``; a watcher may send only ``ping``.

        Raises
        ------
        Dropped
            With the reason (:data:`REASONS`) and a one-line message.
        """
        if isinstance(frame, (bytes, bytearray, memoryview)):
            raise Dropped("binary", "binary frames are not part of the protocol")
        if len(frame) > MAX_MESSAGE_BYTES or len(frame.encode("utf-8", "replace")) > MAX_MESSAGE_BYTES:
            raise Dropped("oversized", f"a message may have at most {MAX_MESSAGE_BYTES} bytes")
        try:
            raw = json.loads(frame, parse_constant=_refuse_constant)
        except Dropped:
            raise
        except (ValueError, RecursionError):  # JSONDecodeError is a ValueError
            raise Dropped("malformed", "a message must be JSON") from None
        if not _all_finite(raw):
            raise Dropped("non-finite", "every number must be finite")
        if not isinstance(raw, dict):
            raise Dropped("not-object", "a message must be a JSON object")
        kind = raw.get("type")
        spec = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
        if spec is None:
            raise Dropped("unknown-type", f"unknown message type {S.describe_value(kind)} "
                          f"(known: {', '.join(MESSAGE_TYPES)})")
        kind = spec.name
        if spec.operator_only and role != OPERATOR:
            raise Dropped("watcher", f"{kind}: watchers are read-only")
        schema = self._specs[kind]
        known = {k: v for k, v in raw.items() if k in schema.fields}
        try:
            message = S.check(known, schema, kind)
        except S.Invalid as exc:
            raise Dropped("invalid", str(exc)) from None
        problem = spec.check(message) if spec.check is not None else None
        if problem is not None:
            raise Dropped("invalid", f"{kind}: {problem}")
        message["type"] = kind
        return message

    def velocity(self, message: Mapping[str, Any]) -> list[float]:
        """A ``command``'s velocity in DOF order (missing axes 0), shape (n_dofs,)."""
        v = message["v"]
        return [float(v.get(n, 0.0)) for n in self.names]

    @staticmethod
    def stamp(message: Mapping[str, Any]) -> dict[str, float | int | None] | None:
        """A ``command``'s own stamp, ``{"seq", "sent"}`` (the page's sequence number and its
        clock when it sent it, ms), which the state echoes for the command the loop applied;
        None if the message carries neither."""
        seq, sent = message.get("seq"), message.get("sent")
        if seq is None and sent is None:
            return None
        return {"seq": None if seq is None else int(seq), "sent": None if sent is None else float(sent)}


class DropCounter:
    """Counts of dropped frames by reason (thread-safe: read by ``/api/state``)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(REASONS, 0)

    def drop(self, reason: str) -> None:
        """Count one frame dropped for ``reason`` (:data:`REASONS`)."""
        with self._lock:
            self._counts[reason] += 1

    def counts(self) -> dict[str, int]:
        """``{reason: count}`` over every reason, and ``total``."""
        with self._lock:
            out = dict(self._counts)
        out["total"] = sum(out.values())
        return out


#: A handler of one checked message: returns the reply to send (or None).
Handler = Callable[[dict[str, Any]], Any]


class Handlers:
    """Checked messages dispatched by ``type`` to one handler each.

    Parameters
    ----------
    table : mapping
        ``{type: handler}``; every type of :data:`MESSAGE_TYPES` needs one, ``default``
        serves those not named.
    default : callable or None
        The handler of the types ``table`` does not name.
    """

    def __init__(self, table: Mapping[str, Handler], default: Handler | None = None) -> None:
        missing = [t for t in MESSAGE_TYPES if t not in table and default is None]
        if missing:
            raise ValueError(f"no handler for {', '.join(missing)}")
        self._table = {t: table.get(t, default) for t in MESSAGE_TYPES}

    def __call__(self, message: dict[str, Any]) -> Any:
        """The reply of the handler of ``message["type"]``."""
        handler = self._table[message["type"]]
        assert handler is not None  # every type has one (checked in __init__)
        return handler(message)


__all__ = ["MAX_MESSAGE_BYTES", "MESSAGE_TYPES", "OPERATOR", "PROTOCOL_VERSION", "REASONS", "WATCHER",
           "DropCounter", "Dropped", "Handlers", "MessageType", "Protocol"]

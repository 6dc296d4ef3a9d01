"""Simulated human operators for shared-teleoperation runs.

Two kinds, with one interface (``reset``, ``command``, ``done``):

- :class:`ReplayOperator` feeds chosen axes of a recording open loop at a speed factor, as
  in the paper's simulations (Sec. 4.2): the recording's velocity plus a stiff correction
  toward its position, as a position-controlled master would command.
- :class:`ReactiveOperator` closes the loop the way a person at the master does (Sec. 4.3):
  it sees the slave through a camera with a perspective bias and noise, reacts with a
  delay, moves toward the next hole at its own pace, lowers the peg when it *believes* the
  peg is over the hole, lifts and shifts when it feels a contact force, and gives a hole
  up after a few failed attempts. Its parameters are drawn per simulated subject.

Operators command velocities in the model's units per second, over all DOFs; the session
keeps only the operator's axes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, NamedTuple

import numpy as np

from teleprim.data.demos import Demo
from teleprim.errors import TeleprimError
from teleprim.numerics.constants import TWO_PI
from teleprim.sharing.roles import SessionContext
from teleprim.task.rig import Rig

#: Gain (1/s) of the replay operator's correction toward the recorded position.
REPLAY_GAIN = 20.0
#: Replay speeds accepted by the command line (a session lasts about 3x the replay).
SPEED_RANGE = (0.05, 20.0)

# The reactive operator's reflexes (model units, mm; seconds).
#: Time constant (s) of its estimate of the peg's perceived planar speed.
SPEED_SMOOTHING = 0.05
#: The perceived speed before the first estimate: high, so the peg counts as moving.
UNKNOWN_SPEED = 1e3
#: Shortest time (s) it assumes between two commands.
MIN_CYCLE = 1e-6
#: Depth below the surface at which the tip counts as in the bore.
BORE_ENTRY = 1.0
#: Gain (1/s) of its height correction while carrying, and of its approach speed by distance.
CARRY_GAIN = 3.0
APPROACH_GAIN = 3.0
#: Planar distance below which it treats the aim as reached (no direction left).
MIN_DISTANCE = 1e-9
#: Extra tolerance above the first hole when it returns there to end the cycle.
RETURN_TOLERANCE = 2.0
#: Fraction of its descent speed in the last ``CAREFUL_HEIGHT`` above the surface.
CAREFUL_FRACTION = 0.4
#: Gain (1/s) of its plane corrections while lowering (human-only).
CORRECTION_GAIN = 2.0
#: Turn (rad) of its search direction after each blocked attempt, about the golden angle:
#: a new direction each time.
SEARCH_TURN = 2.4
#: Depth below the surface beyond which a jammed peg is pulled out as an insertion.
RETRACT_DEPTH = 5.0
#: Height error within which a lift or a retract has reached its goal.
HEIGHT_TOLERANCE = 1.0


class ReplayOperator:
    """Open-loop replay of a recording at ``speed`` times its pace.

    Parameters
    ----------
    recording : Demo
        Its DOF names must be the model's.
    speed : float
        1 replays at the recorded pace, 2 twice as fast.
    gain : float
        Correction toward the recorded position (1/s).
    """

    def __init__(self, recording: Demo, speed: float = 1.0, gain: float = REPLAY_GAIN) -> None:
        if not (np.isfinite(speed) and speed > 0):
            raise TeleprimError(f"operator speed must be a positive number, got {speed!r}")
        self.recording = recording
        self.speed = float(speed)
        self.gain = float(gain)
        t = recording.t - recording.t[0]
        self._t = t
        self._X = recording.X
        self._V = np.gradient(recording.X, t, axis=0)
        self._dX, self._dV = np.diff(self._X, axis=0), np.diff(self._V, axis=0)
        self._tl = t.tolist()  # scalar lookups in the loop are faster on a list
        self._i = 0
        self.duration = float(t[-1] / self.speed)

    @property
    def start(self) -> np.ndarray:
        """The recording's first position, array shape (n_dofs,)."""
        return self._X[0].copy()

    def reset(self, position: np.ndarray, context: SessionContext | None = None) -> None:
        """Nothing to reset: the replay is a function of time."""

    def settings(self) -> dict[str, Any]:
        """What a run records of the operator: ``operator`` and ``speed``."""
        return {"operator": "replay", "speed": float(self.speed)}

    def describe_duration(self) -> str:
        """Words for a run too long to start."""
        return f"the replay at speed {self.speed:g}"

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """Recorded position and velocity (linear interpolation) at session time ``t``."""
        tk = self._tl
        tr = min(t * self.speed, tk[-1])
        i = self._i
        if not (tk[i] <= tr < tk[i + 1]):  # time moves forward: usually the same or next interval
            if i + 2 < len(tk) and tk[i + 1] <= tr < tk[i + 2]:
                i += 1
            else:
                i = max(min(int(np.searchsorted(self._t, tr, side="right")) - 1, len(tk) - 2), 0)
            self._i = i
        w = (tr - tk[i]) / (tk[i + 1] - tk[i])
        x = self._X[i] + w * self._dX[i]
        v = self._V[i] + w * self._dV[i]
        return x, v, tr >= tk[-1]

    def target(self, t: float) -> np.ndarray:
        """The recorded position at session time ``t``, array shape (n_dofs,)."""
        return self._at(t)[0]

    def command(self, t: float, position: np.ndarray, force: float = 0.0) -> np.ndarray:
        """Velocity toward the replay, array shape (n_dofs,)."""
        x, v, ended = self._at(t)
        return (0.0 if ended else self.speed) * v + self.gain * (x - position)

    def done(self, t: float) -> bool:
        """True once the replay's ``duration`` has passed."""
        return t >= self.duration

    def plan(self, dt: float) -> ReplayPlan:
        """The replay at the session's cycles ``t = i * dt``, for a loop that commands every
        cycle: ``plan.command(i, position)`` gives what ``command(i * dt, position)``
        returns, bit for bit, as floats, with the recording's interpolation done in blocks of
        cycles."""
        return ReplayPlan(self, dt)


class ReplayPlan:
    """A :class:`ReplayOperator`'s commands at cycles ``t = i * dt`` (see
    :meth:`ReplayOperator.plan`).

    The recorded position and velocity (the latter times the speed, 0 once the replay has
    ended) are interpolated for :data:`PLAN_BLOCK` cycles at a time, vectorised, with the
    same arithmetic as :meth:`ReplayOperator.command`; per cycle only the correction toward
    the recorded position remains, in plain floats (on 3 values a numpy call costs more than
    the arithmetic). Blocks bound the memory: a run may have millions of cycles.
    """

    def __init__(self, operator: ReplayOperator, dt: float) -> None:
        self.operator = operator
        self.dt = float(dt)
        self.gain = float(operator.gain)
        self._lo = self._hi = 0
        self._x: list[list[float]] | None = None
        self._v: list[list[float]] | None = None
        self._xa = self._va = np.zeros((0, 0))
        self._commands = 0

    def _block(self, i: int) -> None:
        op = self.operator
        idx = np.arange(i, i + PLAN_BLOCK)
        tk = op._t
        tr = np.minimum(idx * self.dt * op.speed, tk[-1])  # i * dt, as in the loop
        k = np.clip(np.searchsorted(tk, tr, side="right") - 1, 0, tk.size - 2)
        w = ((tr - tk[k]) / (tk[k + 1] - tk[k]))[:, None]
        speed = np.where(tr >= tk[-1], 0.0, op.speed)[:, None]
        self._xa = op._X[k] + w * op._dX[k]
        self._va = speed * (op._V[k] + w * op._dV[k])
        self._x = self._v = None  # as lists once the block has had ROW_COMMANDS commands
        self._commands = 0
        self._lo, self._hi = i, i + PLAN_BLOCK

    def compiled_block(self, i: int) -> tuple[int, tuple]:
        """The block of cycles holding cycle ``i`` for a compiled loop: its end ``hi`` and
        ``((lo, x, v, gain, end), None)``: the recorded position and velocity at cycles ``lo .. hi - 1``
        (arrays shape (hi - lo, n_dofs), the values :meth:`command` uses), the gain and the
        time from which the operator is done; ``command(i, p)`` is ``v[i - lo] + gain * (x[i -
        lo] - p)`` per axis."""
        if not self._lo <= i < self._hi:
            self._block(i)
        return self._hi, ((self._lo, self._xa, self._va, self.gain, float(self.operator.duration)), None)

    def command(self, i: int, position: Sequence[float]) -> list[float]:
        """The command of cycle ``i`` at the slave's ``position``.

        Parameters
        ----------
        i : int
            Cycle, ``t = i * dt``.
        position : sequence of float, length n_dofs

        Returns
        -------
        list of float, length n_dofs
        """
        if not self._lo <= i < self._hi:
            self._block(i)
        j = i - self._lo
        g = self.gain
        if self._x is None or self._v is None:
            # The few cycles a compiled loop leaves to Python read their row alone (the
            # block's lists cost ~0.8 ms); a Python loop's block becomes lists (the same floats).
            self._commands += 1
            if self._commands <= ROW_COMMANDS:
                return [v + g * (x - p) for x, v, p in zip(self._xa[j].tolist(), self._va[j].tolist(), position,
                                                           strict=True)]
            self._x, self._v = self._xa.tolist(), self._va.tolist()
        return [v + g * (x - p) for x, v, p in zip(self._x[j], self._v[j], position, strict=True)]


#: Cycles a :class:`ReplayPlan` interpolates at once (two arrays of this many rows).
PLAN_BLOCK = 4096
#: Commands of a block a :class:`ReplayPlan` reads row by row before it makes the block's lists.
ROW_COMMANDS = 64


@dataclass(frozen=True)
class Subject:
    """Parameters of one simulated operator (lengths in model units, mm; times in s).

    Attributes
    ----------
    speed : float
        Cruise speed of the peg in the plane (model units/s).
    descend_speed : float
        Speed of lowering and lifting the peg (model units/s).
    delay : float
        Visual reaction delay (s): the operator acts on what it saw this long ago.
    bias : array, shape (2,)
        Perspective bias of the perceived plane position (model units).
    noise : float
        Stationary standard deviation of the slowly drifting (Ornstein-Uhlenbeck) error of
        the perceived plane position (model units).
    tolerance : float
        Planar error below which the operator believes the peg is over the hole.
    depth : float
        How deep the operator pushes the peg into a hole (model units below the surface).
    dwell : float
        Time the operator holds the peg at the bottom of an insertion (s).
    retries : int
        Attempts at a hole before giving it up.
    haptic_delay : float
        Reaction delay to a felt contact force (s); shorter than the visual one.
    rest_height : float
        Height above the surface at which the operator carries the peg between holes.
    hover : float
        Height above the surface to which it lifts the peg after a blocked attempt.
    search_step : float
        How far it shifts its aim after a blocked attempt (model units).
    learn_rate : float
        Fraction of the perception error seen at an insertion by which it corrects its
        estimate of its own bias (0: never adapts).
    patience : float
        Time (s) it waits for a hole (shared modes) or works at one before giving it up.
    parallax : array, shape (2,)
        Uncompensated camera parallax: the perceived plane position shifts by this vector per
        model unit of peg height above the surface (the camera looks at the plate at an
        angle, so a raised peg appears displaced along the viewing direction).
    variability : float
        Trial-to-trial relative variation (log-normal sigma) of its speeds; its confirmation
        time before each decision varies log-normally with sigma ``2 * variability``.
    """

    speed: float
    descend_speed: float
    delay: float
    bias: np.ndarray
    noise: float
    tolerance: float
    depth: float
    dwell: float
    retries: int
    haptic_delay: float = 0.08
    rest_height: float = 40.0
    hover: float = 6.0
    search_step: float = 3.0
    learn_rate: float = 0.5
    patience: float = 10.0
    parallax: np.ndarray = field(default_factory=lambda: np.zeros(2))
    variability: float = 0.0

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Subject:
        """A random subject (engineering students without teleoperation experience)."""
        angle = rng.uniform(0, TWO_PI)
        view = angle + rng.normal(0, 0.5)  # the camera's viewing direction in the plane
        return cls(
            speed=float(rng.uniform(40.0, 80.0)),
            descend_speed=float(rng.uniform(40.0, 80.0)),
            delay=float(rng.uniform(0.15, 0.30)),
            bias=float(rng.uniform(1.0, 4.0)) * np.array([np.cos(angle), np.sin(angle)]),
            noise=float(rng.uniform(0.3, 1.0)),
            tolerance=float(rng.uniform(1.0, 2.5)),
            depth=float(rng.uniform(10.0, 18.0)),
            dwell=float(rng.uniform(0.2, 0.6)),
            retries=int(rng.integers(2, 5)),
            haptic_delay=float(rng.uniform(0.05, 0.12)),
            rest_height=float(rng.uniform(35.0, 50.0)),
            hover=float(rng.uniform(4.0, 8.0)),
            search_step=float(rng.uniform(2.0, 4.0)),
            learn_rate=float(rng.uniform(0.3, 0.7)),
            patience=float(rng.uniform(8.0, 14.0)),
            parallax=float(rng.uniform(0.0, 0.08)) * np.array([np.cos(view), np.sin(view)]),
            variability=float(rng.uniform(0.05, 0.15)),
        )

    def ideal(self) -> Subject:
        """The same subject with perfect perception (no bias, no noise)."""
        return replace(self, bias=np.zeros(2), noise=0.0, parallax=np.zeros(2))


def _hypot(a: float, b: float) -> float:
    """``numpy.hypot`` of two floats (the C library's; :func:`math.hypot` rounds differently
    in about 1 case in 200, and the operator's runs are kept to the bit)."""
    return float(np.hypot(a, b))


class _Percept(NamedTuple):
    """One cycle's perception of the reactive operator (see :meth:`ReactiveOperator._perceive`;
    a tuple: built every cycle, it must be cheap).

    ``raw``, ``seen``, ``target``, ``err`` are plane vectors, pairs of floats (not arrays: on
    two numbers a numpy call costs more than the arithmetic, and the operator runs every
    control cycle); ``y_seen`` the height it sees, ``y_now`` the one it feels; ``felt`` the
    delayed force (N); ``dist`` the planar error to its aim; ``reach`` the distance at which
    the peg counts as near the hole.
    """

    t: float
    dt: float
    raw: tuple[float, float]
    seen: tuple[float, float]
    y_seen: float
    y_now: float
    felt: float
    in_bore: bool
    target: tuple[float, float]
    err: tuple[float, float]
    dist: float
    returning: bool
    reach: float


class ReactiveOperator:
    """A closed-loop operator model for human-only and shared runs.

    Perception: the operator sees the peg's plane position as it was ``delay`` ago, plus its
    perspective ``bias``, the camera's ``parallax`` times the peg's height, and a slowly
    drifting Ornstein-Uhlenbeck error (std ``noise``, correlation time :attr:`NOISE_TIME`),
    minus its current estimate of its own bias; it feels the contact force ``haptic_delay``
    late and the height of the peg directly (the master handle's position), and uses the
    seen height for carrying.

    The cycle: holes in the rig's order, then back above the first hole. At a hole:

    ``approach``
        At carrying height. Human-only: steer the plane toward where it believes the hole
        is (speed ``min(speed, 3 * distance)``) and lower once the error looks below its
        tolerance for ~0.1 s (its confirmation time). Shared modes (the agent drives the plane): wait until the peg
        it sees has settled (planar speed < :attr:`SETTLED_SPEED`) within ``hole_radius +
        tolerance`` of the hole for its confirmation time, then lower.
    ``descend``
        Lower at ``descend_speed`` (slower in the last few mm above the surface), with small
        plane corrections (human-only) until the tip enters the bore, none below. A contact
        force felt with the tip still above the surface is a *blocked* attempt: lift to
        ``hover``, shift the aim by ``search_step`` in a new direction (human-only), retry;
        after ``retries`` blocked attempts give the hole up. A large force in the bore
        (the agent dragging the peg away) makes it pull out.
    ``dwell`` / ``retract``
        Hold ``dwell`` s at ``depth``, correct its bias estimate by ``learn_rate`` times the
        error it now sees (the peg is in the hole), lift to carrying height, next hole.

    In the shared modes a hole also counts as given up when the agent takes the peg away
    from it (to the next hole) before the operator lowered, or after ``patience`` s. The
    operator is :meth:`done` once it is back above the first hole (shared modes: the peg
    has settled there, or ``patience`` s after the last hole).

    A shared mode where the operator drives one plane axis as well (``--operator-axes x,y``
    or ``y,z``, Fig. 9's two-axis cases): it steers that axis toward the hole as it would
    alone (corrections and search shifts on that axis only) and waits for the agent's axis
    to bring the peg within reach of the hole on it and settle there (its perceived speed on
    that axis); a later hole reached on the agent's axis, or ``patience`` s, gives the hole
    up. With the plane wholly the agent's, or wholly its own, it is as above.

    Parameters
    ----------
    rig : Rig
    names : sequence of str
        The model's DOF names (must contain the rig's axes).
    subject : Subject
    rest_height : float, optional
        Overrides the subject's carrying height above the surface (model units).
    force_threshold : float
        Contact force (N) the operator reacts to.
    jam_force : float
        Force (N) in the bore at which the operator pulls the peg out.
    """

    #: Correlation time (s) of the perception error: a person's misjudgement drifts slowly.
    NOISE_TIME = 0.5
    #: Perceived planar speed (model units/s) below which the peg counts as settled.
    SETTLED_SPEED = 5.0
    #: Time (s) a condition must look true before the operator acts on it.
    CONFIRM = 0.1
    #: Height above the surface (model units) below which the operator lowers carefully.
    CAREFUL_HEIGHT = 5.0

    def __init__(self, rig: Rig, names: Sequence[str], subject: Subject, rest_height: float | None = None,
                 force_threshold: float = 0.5, jam_force: float = 3.0) -> None:
        names = list(names)
        try:
            self._ia, self._ib = names.index(rig.plane_axes[0]), names.index(rig.plane_axes[1])
            self._iy = names.index(rig.insert_axis)
        except ValueError:
            raise TeleprimError(f"operator: the model's DOFs {names} lack the rig's axes") from None
        self.rig = rig
        self.subject = subject
        self.rest = rig.plate_height + float(subject.rest_height if rest_height is None else rest_height)
        self.force_threshold = float(force_threshold)
        self.jam_force = float(jam_force)
        self.n = len(names)

    #: A reactive operator ends when it has finished its cycle, not at a set time, and
    #: starts wherever the session puts the slave.
    duration: float | None = None
    start: np.ndarray | None = None

    def settings(self) -> dict[str, Any]:
        """What a run records of the operator: ``operator`` and ``speed`` (none: its own pace)."""
        return {"operator": "reactive", "speed": None}

    def reset(self, position: np.ndarray, context: SessionContext | None = None) -> None:
        """Start a trial at ``position``, array shape (n_dofs,).

        From the session's ``context``: the random stream of its perception and pace, the
        control period (its delays in cycles), and whether it drives the plane
        (``operator_only``; a shared mode's agent drives it otherwise). Without one: seed 0,
        1 ms, the plane its own.
        """
        if context is None:
            own: tuple[bool, ...] = (True, True)
            rng, controls_plane, dt = np.random.default_rng(0), True, 1e-3
        else:
            rng, controls_plane, dt = context.rng, context.operator_only, context.dt
            plane = (context.names[self._ia], context.names[self._ib])
            own = (True, True) if controls_plane else tuple(a in context.operator_axes for a in plane)
        self.rng = rng
        self.controls_plane = bool(controls_plane)
        # One plane axis its own, the other the agent's (the two-axis shared cases): the plane
        # indices (0: the rig's first plane axis) of its axis and the agent's.
        self._split: tuple[int, int] | None = (own.index(True), own.index(False)) if any(own) and not all(own) \
            else None
        self._agent_speed = UNKNOWN_SPEED  # perceived speed on the agent's plane axis (mixed)
        self._agent_from: float | None = None
        sub, rig = self.subject, self.rig
        # The rig's and the subject's numbers the cycle uses, as floats (see _Percept).
        self._holes = [(float(h[0]), float(h[1])) for h in np.asarray(rig.holes, float)]
        self._reach = rig.hole_radius + sub.tolerance
        self._bias = (float(sub.bias[0]), float(sub.bias[1]))
        self._parallax = (float(sub.parallax[0]), float(sub.parallax[1]))
        self._noise = self.rng.normal(0, sub.noise, 2).tolist() if sub.noise > 0 else [0.0, 0.0]
        self._bias_est = (0.0, 0.0)
        self._prev_seen: tuple[float, float] | None = None
        self._speed = UNKNOWN_SPEED  # unknown yet: "moving"
        self.hole = 0
        self.attempt = 0
        self.state = "approach"
        self.timer = 0.0
        self.hole_time = 0.0  # time spent on the current hole
        self._near = False  # the peg has been seen near the current hole (shared modes)
        self._carry = self.rest
        self.offset = (0.0, 0.0)  # the operator's shift of its aim (search after a miss)
        self._search_angle = float(self.rng.uniform(0, TWO_PI))
        self.missed: list[int] = []
        self.inserted: list[int] = []
        steps = max(1, round(sub.delay / dt))
        # What it sees and feels, delayed: rings of the last cycles' (first plane axis, second,
        # height) and contact force, the next one to overwrite (the oldest) at the head.
        self._seen: list[Sequence[float]] = [self._plane_and_height(position)] * steps
        fsteps = max(1, round(sub.haptic_delay / dt))
        self._felt: list[float] = [0.0] * fsteps
        self._seen_head = self._felt_head = 0
        pace = float(np.exp(self.rng.normal(0, sub.variability))) if sub.variability > 0 else 1.0
        self._v, self._vd = sub.speed * pace, sub.descend_speed * pace
        # The draws from here on are all normal: taken from blocks of standard normals, the
        # same stream (numpy's normal(0, scale) is 0 + scale * standard_normal()).
        self._normals: list[float] = []
        self._normals_array = np.zeros(0)  # the same block, for the compiled cycles
        self._drawn = 0
        self._compiled: tuple | None = None  # the arrays of compiled_block, until end_block
        self._compiled_tables: tuple[np.ndarray, np.ndarray] | None = None  # its constants and holes, per trial
        self._confirm = self._draw_confirm()
        self._last_t = 0.0
        self._finished = False
        self.finish_time: float | None = None

    #: Standard normals drawn at a time (:meth:`_standard_normal`).
    NORMAL_BLOCK = 4096

    def _standard_normal(self) -> float:
        """The next standard normal of the operator's stream."""
        if self._drawn == len(self._normals):
            self._next_normals()
        z = self._normals[self._drawn]
        self._drawn += 1
        return z

    def _next_normals(self) -> None:
        self._normals_array = self.rng.standard_normal(self.NORMAL_BLOCK)
        self._normals, self._drawn = self._normals_array.tolist(), 0

    def _draw_confirm(self) -> float:
        sd = 2.0 * self.subject.variability
        if sd <= 0:
            return self.CONFIRM
        return self.CONFIRM * float(np.exp(sd * self._standard_normal()))

    def _plane_and_height(self, position) -> tuple[float, float, float]:
        return float(position[self._ia]), float(position[self._ib]), float(position[self._iy])

    # --- perception ---------------------------------------------------------------------
    def _perceived_plane(self, dt: float) -> tuple[float, float]:
        """Raw perceived plane position (bias and drifting error, before self-correction)."""
        sub, noise = self.subject, self._noise
        if sub.noise > 0:
            a = min(dt / self.NOISE_TIME, 1.0)
            k = sub.noise * math.sqrt(2 * a)
            z0 = self._standard_normal()
            z1 = self._standard_normal()
            noise[0] += -a * noise[0] + k * z0
            noise[1] += -a * noise[1] + k * z1
        pa, pb, py = self._seen[self._seen_head]
        height = py - self.rig.plate_height
        (b0, b1), (c0, c1) = self._bias, self._parallax
        return pa + b0 + c0 * height + noise[0], pb + b1 + c1 * height + noise[1]

    def _target(self) -> tuple[float, float]:
        return self._holes[self.hole] if self.hole < len(self._holes) else self._holes[0]

    def _next_hole(self, inserted: bool) -> None:
        (self.inserted if inserted else self.missed).append(self.hole)
        self.hole += 1
        self.attempt, self.offset = 0, (0.0, 0.0)
        self.state, self.timer, self.hole_time, self._near = "approach", 0.0, 0.0, False
        self._carry = self.rest
        self._agent_from = None

    def _perceive(self, t: float, position: np.ndarray, force: float) -> _Percept | None:
        """What the operator sees and feels this cycle (delayed, biased, noisy), and where
        it aims; None once it has finished (it still perceives, so its noise runs on)."""
        dt = max(t - self._last_t, MIN_CYCLE)
        self._last_t = t
        now = self._plane_and_height(position)
        seen_ring, felt_ring = self._seen, self._felt
        h = self._seen_head
        seen_ring[h] = now
        self._seen_head = h = (h + 1) % len(seen_ring)
        f = self._felt_head
        felt_ring[f] = float(force)
        self._felt_head = f = (f + 1) % len(felt_ring)
        raw = self._perceived_plane(dt)
        bias = self._bias_est
        seen = (raw[0] - bias[0], raw[1] - bias[1])
        pa, pb, y_seen = seen_ring[h]
        prev = self._prev_seen
        if prev is not None:
            sp = _hypot(pa - prev[0], pb - prev[1]) / dt
            self._speed += min(dt / SPEED_SMOOTHING, 1.0) * (sp - self._speed)
            if self._split is not None:
                j = self._split[1]
                sa = abs((pa, pb)[j] - prev[j]) / dt
                self._agent_speed += min(dt / SPEED_SMOOTHING, 1.0) * (sa - self._agent_speed)
        self._prev_seen = (pa, pb)
        if self._finished:
            return None
        rig = self.rig
        y_now = now[2]  # felt through the master handle
        target, offset = self._target(), self.offset
        err = (target[0] + offset[0] - seen[0], target[1] + offset[1] - seen[1])
        return _Percept(t=t, dt=dt, raw=raw, seen=seen, y_seen=y_seen, y_now=y_now, felt=felt_ring[f],
                        in_bore=y_now < rig.plate_height - BORE_ENTRY, target=target, err=err,
                        dist=_hypot(*err), returning=self.hole >= len(self._holes), reach=self._reach)

    def command(self, t: float, position: np.ndarray, force: float = 0.0) -> np.ndarray:
        """Velocity the operator commands now, array shape (n_dofs,): what its current
        state (``approach``, ``descend``, ``dwell``, ``lift``/``retract``/``giveup``) does
        with what it perceives."""
        p = self._perceive(t, position, force)
        v = np.zeros(self.n)
        if p is None:
            return v
        self.hole_time += p.dt
        self._STATES[self.state](self, v, p)
        return v

    def _carry_speed(self, height: float, p: _Percept) -> float:
        """Vertical speed toward carrying ``height`` from the height it sees."""
        return min(max(CARRY_GAIN * (height - p.y_seen), -self._vd), self._vd)

    def _approach(self, v: np.ndarray, p: _Percept) -> None:
        """At carrying height: steer toward the hole (human-only) or wait for the agent to
        bring the peg there (shared), then lower once it believes the peg is over it."""
        sub, rig = self.subject, self.rig
        v[self._iy] = self._carry_speed(self._carry, p)
        if self._split is not None:
            believes = self._approach_mixed(v, p, *self._split)
            if believes is None:
                return
        elif self.controls_plane:
            dist, (e0, e1) = p.dist, p.err
            if dist > MIN_DISTANCE:
                m = min(self._v, APPROACH_GAIN * dist)
                v[self._ia], v[self._ib] = e0 / dist * m, e1 / dist * m
            believes = dist < (sub.tolerance if not p.returning else sub.tolerance + RETURN_TOLERANCE)
        else:
            settled = self._speed < self.SETTLED_SPEED
            near = p.dist < p.reach
            self._near |= near
            believes = near and settled
            if not p.returning:
                # The agent took the peg on to a later hole: this one is lost.
                s0, s1 = p.seen
                later = [j for j in range(self.hole + 1, rig.n_holes)
                         if _hypot(self._holes[j][0] - s0, self._holes[j][1] - s1) < p.reach]
                if later and settled:
                    while self.hole < later[0]:
                        self._next_hole(False)
                    return
                if self.hole_time > sub.patience:
                    self._next_hole(False)
                    return
            elif self.hole_time > sub.patience:
                believes, self.timer = True, self._confirm  # stop the recording anyway
        if believes:
            self.timer += p.dt
            if self.timer >= self._confirm:
                self._confirm = self._draw_confirm()
                if p.returning:
                    self._finished, self.finish_time = True, p.t
                else:
                    self.state, self.timer = "descend", 0.0
        else:
            self.timer = 0.0

    def _approach_mixed(self, v: np.ndarray, p: _Percept, own: int, agent: int) -> bool | None:
        """:meth:`_approach` with plane axis ``own`` its own and ``agent`` the agent's: steer
        its axis, wait for the agent's; whether it believes the peg is over the hole (None:
        the hole given up)."""
        sub, rig = self.subject, self.rig
        e_own = float(p.err[own])
        if abs(e_own) > MIN_DISTANCE:
            v[(self._ia, self._ib)[own]] = math.copysign(1.0, e_own) * min(self._v, APPROACH_GAIN * abs(e_own))
        near = abs(float(p.err[agent])) < p.reach
        self._near |= near
        tolerance = sub.tolerance if not p.returning else sub.tolerance + RETURN_TOLERANCE
        believes = near and self._agent_speed < self.SETTLED_SPEED and abs(e_own) < tolerance
        if self._agent_from is None:
            self._agent_from = float(p.seen[agent])  # where the agent's axis was as this hole began
        if not p.returning:
            # The agent took the peg on to a later hole on its axis: this one is lost. Only a
            # move of the agent's: a later hole on the coordinate the peg is at already (the
            # last hole's) says nothing.
            holes = self._holes
            here = holes[self.hole][agent]
            moved = abs(float(p.seen[agent]) - self._agent_from) >= p.reach
            later = [j for j in range(self.hole + 1, rig.n_holes)
                     if moved and abs(holes[j][agent] - p.seen[agent]) < p.reach
                     and abs(holes[j][agent] - here) >= p.reach]
            if later and self._agent_speed < self.SETTLED_SPEED:
                while self.hole < later[0]:
                    self._next_hole(False)
                return None
            if self.hole_time > sub.patience:
                self._next_hole(False)
                return None
        elif self.hole_time > sub.patience:
            believes, self.timer = True, self._confirm  # stop the recording anyway
        return believes

    def _descend(self, v: np.ndarray, p: _Percept) -> None:
        """Lower the peg; a force above the surface is a blocked attempt (lift, aim
        elsewhere, retry or give up), a large one in the bore pulls the peg out."""
        sub = self.subject
        surface = self.rig.plate_height
        above = p.y_now - surface
        speed = self._vd if above > self.CAREFUL_HEIGHT else CAREFUL_FRACTION * self._vd
        v[self._iy] = -speed
        lo, hi = -self._v, self._v
        if self.controls_plane and not p.in_bore:
            v[self._ia], v[self._ib] = (min(max(CORRECTION_GAIN * e, lo), hi) for e in p.err)
        elif self._split is not None and not p.in_bore:
            k = self._split[0]
            v[(self._ia, self._ib)[k]] = min(max(CORRECTION_GAIN * p.err[k], lo), hi)
        if p.felt > self.force_threshold and not p.in_bore:
            # Blocked by the plate (felt late): lift, look again, aim a bit elsewhere.
            self.attempt += 1
            if self.attempt >= sub.retries:
                self.state = "giveup"
            else:
                self._search_angle += SEARCH_TURN
                if self.controls_plane or self._split is not None:
                    shift = [sub.search_step * float(np.cos(self._search_angle)),
                             sub.search_step * float(np.sin(self._search_angle))]
                    if self._split is not None:
                        shift[self._split[1]] = 0.0  # the agent's axis
                    self.offset = (self.offset[0] + shift[0], self.offset[1] + shift[1])
                self.state, self._carry = "lift", surface + sub.hover
        elif p.in_bore and p.felt > self.jam_force:
            self.state = "retract" if p.y_now < surface - RETRACT_DEPTH else "giveup"
        elif p.y_now <= surface - sub.depth:
            self.state, self.timer = "dwell", 0.0

    def _dwell(self, v: np.ndarray, p: _Percept) -> None:
        """Hold the peg in the hole, learn its own bias from what it sees, then retract."""
        sub = self.subject
        if self.timer == 0.0:
            # The peg is in the hole: what it sees now is its own perception error.
            (r0, r1), (t0, t1), (b0, b1) = p.raw, p.target, self._bias_est
            self._bias_est = (b0 + sub.learn_rate * (r0 - t0 - b0), b1 + sub.learn_rate * (r1 - t1 - b1))
        self.timer += p.dt
        if self.timer >= sub.dwell or p.felt > self.jam_force:
            self.state = "retract"

    def _rise(self, v: np.ndarray, p: _Percept) -> None:
        """``lift`` (after a blocked attempt, to hover height), ``retract`` and ``giveup``
        (to carrying height, then the next hole)."""
        v[self._iy] = self._vd
        goal = self._carry if self.state == "lift" else self.rest
        if p.y_now >= goal - HEIGHT_TOLERANCE:
            if self.state == "lift":
                self.state, self.timer = "approach", 0.0
            else:
                self._next_hole(self.state == "retract")

    #: The step of each state.
    _STATES: ClassVar[dict[str, Callable[[ReactiveOperator, np.ndarray, _Percept], None]]] = {
        "approach": _approach, "descend": _descend, "dwell": _dwell,
        "lift": _rise, "retract": _rise, "giveup": _rise,
    }

    def done(self, t: float) -> bool:
        """True once it is back above the first hole (see the class docstring)."""
        return self._finished

    # --- the compiled cycles ----------------------------------------------------------------
    #: The methods the kernel stands for: an operator whose class or instance replaces one
    #: (a subclass, a wrapped ``command`` that logs) runs in the Python loop.
    _CYCLE_METHODS = ("command", "_perceive", "_perceived_plane", "_standard_normal", "_next_normals",
                      "_draw_confirm", "_target", "_next_hole", "_carry_speed", "_approach", "_approach_mixed",
                      "_descend", "_dwell", "_rise", "_STATES", "_plane_and_height")

    @property
    def compiled_block(self) -> Callable[[int], tuple[int, tuple]] | None:
        """:meth:`_compiled_block`, or None where the kernel would not be this operator's
        cycle (a method of it replaced): the loop then runs it in Python."""
        cls = type(self)
        if any(name in vars(self) or getattr(cls, name) is not getattr(ReactiveOperator, name)
               for name in ReactiveOperator._CYCLE_METHODS):
            return None
        return self._compiled_block

    def _compiled_block(self, i: int) -> tuple[int, tuple]:
        """For a compiled loop (:class:`~teleprim.sharing.roles.CompiledSlave`): the cycles
        it may run from ``i`` on (all) and ``(None, reactive)``, ``reactive`` the state
        arrays of :func:`teleprim.sim.reactive_kernel.reactive_command` (``st, seen, felt,
        normals, par, holes, events, v``), which run this operator's :meth:`command` on
        them. :meth:`end_block` takes the state back; until then this object's own is stale."""
        from teleprim.sim import reactive_kernel as rk

        if self._compiled is not None:
            raise RuntimeError("compiled_block: the last block was not ended (end_block)")
        codes = {name: k for k, name in enumerate(rk.STATE_NAMES)}
        st = np.zeros(rk.N_STATE)
        st[rk.S_NOISE0], st[rk.S_NOISE1] = self._noise
        st[rk.S_BIAS0], st[rk.S_BIAS1] = self._bias_est
        if self._prev_seen is not None:
            st[rk.S_PREV0], st[rk.S_PREV1] = self._prev_seen
            st[rk.S_HAS_PREV] = 1.0
        st[rk.S_SPEED], st[rk.S_AGENT_SPEED] = self._speed, self._agent_speed
        if self._agent_from is not None:
            st[rk.S_AGENT_FROM], st[rk.S_HAS_AGENT_FROM] = self._agent_from, 1.0
        st[rk.S_HOLE], st[rk.S_ATTEMPT], st[rk.S_STATE] = self.hole, self.attempt, codes[self.state]
        st[rk.S_TIMER], st[rk.S_HOLE_TIME], st[rk.S_NEAR] = self.timer, self.hole_time, float(self._near)
        st[rk.S_CARRY], (st[rk.S_OFFSET0], st[rk.S_OFFSET1]) = self._carry, self.offset
        st[rk.S_SEARCH_ANGLE], st[rk.S_CONFIRM], st[rk.S_LAST_T] = self._search_angle, self._confirm, self._last_t
        st[rk.S_FINISHED] = float(self._finished)
        st[rk.S_FINISH_TIME] = 0.0 if self.finish_time is None else self.finish_time
        if self._drawn == len(self._normals):  # none left: the next block now (the same stream)
            self._next_normals()
        st[rk.S_DRAWN], st[rk.S_SEEN_HEAD], st[rk.S_FELT_HEAD] = self._drawn, self._seen_head, self._felt_head
        if self._compiled_tables is None:
            self._compiled_tables = (self._compiled_constants(rk), np.array(self._holes, dtype=float).reshape(-1, 2))
        par, holes = self._compiled_tables
        events = np.zeros((2, len(self._holes) + 1), dtype=np.int64)
        v = np.zeros(self.n)
        self._compiled = (st, np.array(self._seen, dtype=float).reshape(-1, 3), np.array(self._felt, dtype=float),
                          self._normals_array, par, holes, events, v)
        return np.iinfo(np.int64).max, (None, self._compiled)

    def _compiled_constants(self, rk) -> np.ndarray:
        sub, rig = self.subject, self.rig
        par = np.zeros(rk.N_PAR)
        par[rk.P_IA], par[rk.P_IB], par[rk.P_IY] = self._ia, self._ib, self._iy
        par[rk.P_CONTROLS_PLANE] = float(self.controls_plane)
        par[rk.P_OWN], par[rk.P_AGENT] = self._split if self._split is not None else (-1, -1)
        par[rk.P_PLATE], par[rk.P_REACH], par[rk.P_TOLERANCE] = rig.plate_height, self._reach, sub.tolerance
        par[rk.P_NOISE], (par[rk.P_BIAS0], par[rk.P_BIAS1]) = sub.noise, self._bias
        par[rk.P_PARALLAX0], par[rk.P_PARALLAX1] = self._parallax
        par[rk.P_SPEED], par[rk.P_DESCEND], par[rk.P_DEPTH] = self._v, self._vd, sub.depth
        par[rk.P_DWELL], par[rk.P_RETRIES], par[rk.P_HOVER] = sub.dwell, sub.retries, sub.hover
        par[rk.P_SEARCH_STEP], par[rk.P_LEARN_RATE], par[rk.P_PATIENCE] = sub.search_step, sub.learn_rate, sub.patience
        par[rk.P_VARIABILITY], par[rk.P_REST] = sub.variability, self.rest
        par[rk.P_FORCE_THRESHOLD], par[rk.P_JAM_FORCE] = self.force_threshold, self.jam_force
        par[rk.P_NOISE_TIME], par[rk.P_SETTLED] = self.NOISE_TIME, self.SETTLED_SPEED
        par[rk.P_CONFIRM], par[rk.P_CAREFUL_HEIGHT] = self.CONFIRM, self.CAREFUL_HEIGHT
        return par

    def end_block(self) -> None:
        """Take back the state the compiled cycles left in :meth:`compiled_block`'s arrays."""
        from teleprim.sim import reactive_kernel as rk

        if self._compiled is None:
            return
        st_a, seen, felt, _normals, _par, _holes, events, _v = self._compiled
        self._compiled = None
        st = st_a.tolist()
        self._noise = [st[rk.S_NOISE0], st[rk.S_NOISE1]]
        self._bias_est = (st[rk.S_BIAS0], st[rk.S_BIAS1])
        self._prev_seen = (st[rk.S_PREV0], st[rk.S_PREV1]) if st[rk.S_HAS_PREV] else None
        self._speed, self._agent_speed = st[rk.S_SPEED], st[rk.S_AGENT_SPEED]
        self._agent_from = st[rk.S_AGENT_FROM] if st[rk.S_HAS_AGENT_FROM] else None
        self.hole, self.attempt = int(st[rk.S_HOLE]), int(st[rk.S_ATTEMPT])
        self.state = rk.STATE_NAMES[int(st[rk.S_STATE])]
        self.timer, self.hole_time, self._near = st[rk.S_TIMER], st[rk.S_HOLE_TIME], bool(st[rk.S_NEAR])
        self._carry, self.offset = st[rk.S_CARRY], (st[rk.S_OFFSET0], st[rk.S_OFFSET1])
        self._search_angle, self._confirm, self._last_t = st[rk.S_SEARCH_ANGLE], st[rk.S_CONFIRM], st[rk.S_LAST_T]
        self._finished = bool(st[rk.S_FINISHED])
        self.finish_time = st[rk.S_FINISH_TIME] if self._finished else None
        self._drawn, self._seen_head, self._felt_head = (int(st[rk.S_DRAWN]), int(st[rk.S_SEEN_HEAD]),
                                                         int(st[rk.S_FELT_HEAD]))
        self._seen = seen.tolist()
        self._felt = felt.tolist()
        self.inserted.extend(events[0, :int(st[rk.S_N_INSERTED])].tolist())
        self.missed.extend(events[1, :int(st[rk.S_N_MISSED])].tolist())


def load_operator(path) -> Demo:
    """A recording to replay (CSV or NPZ, as for demonstrations)."""
    from teleprim.data.demos import load_demo

    return load_demo(path)


__all__ = ["PLAN_BLOCK", "REPLAY_GAIN", "ReactiveOperator", "ReplayOperator", "ReplayPlan", "Subject", "load_operator"]

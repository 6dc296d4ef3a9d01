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

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teleprim.data.demos import Demo
from teleprim.errors import TeleprimError
from teleprim.sim.rig import Rig

#: Gain (1/s) of the replay operator's correction toward the recorded position.
REPLAY_GAIN = 20.0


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
        self.duration = float(t[-1] / self.speed)

    @property
    def start(self) -> np.ndarray:
        """The recording's first position, array shape (n_dofs,)."""
        return self._X[0].copy()

    def reset(self, position: np.ndarray, rng: np.random.Generator | None = None) -> None:  # noqa: ARG002
        """Nothing to reset: the replay is a function of time."""

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """Recorded position and velocity (linear interpolation) at session time ``t``."""
        tr = min(t * self.speed, self._t[-1])
        i = min(int(np.searchsorted(self._t, tr, side="right")) - 1, self._t.size - 2)
        i = max(i, 0)
        w = (tr - self._t[i]) / (self._t[i + 1] - self._t[i])
        x = self._X[i] + w * (self._X[i + 1] - self._X[i])
        v = self._V[i] + w * (self._V[i + 1] - self._V[i])
        return x, v, tr >= self._t[-1]

    def target(self, t: float) -> np.ndarray:
        """The recorded position at session time ``t``, array shape (n_dofs,)."""
        return self._at(t)[0]

    def command(self, t: float, position: np.ndarray, force: float = 0.0) -> np.ndarray:  # noqa: ARG002
        """Velocity toward the replay, array shape (n_dofs,)."""
        x, v, ended = self._at(t)
        return (0.0 if ended else self.speed) * v + self.gain * (x - position)

    def done(self, t: float) -> bool:
        return t >= self.duration


@dataclass(frozen=True)
class Subject:
    """Parameters of one simulated operator.

    Attributes
    ----------
    speed : float
        Cruise speed of the peg in the plane (model units/s).
    descend_speed : float
        Speed of lowering and lifting the peg (model units/s).
    delay : float
        Reaction delay (s): the operator acts on what it saw this long ago.
    bias : array, shape (2,)
        Perspective bias of the perceived plane position (model units).
    noise : float
        Standard deviation of the perceived plane position (model units).
    tolerance : float
        Planar error below which the operator believes the peg is over the hole.
    depth : float
        How deep the operator pushes the peg into a hole (model units below the surface).
    dwell : float
        Time the operator holds the peg at the bottom of an insertion (s).
    retries : int
        Attempts at a hole before giving it up.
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

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Subject:
        """A random subject (engineering students without teleoperation experience)."""
        angle = rng.uniform(0, 2 * np.pi)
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
        )


class ReactiveOperator:
    """A closed-loop operator model for human-only and shared runs.

    The operator works through the rig's holes in order, then returns above the first.
    Above a hole it lowers the peg once it believes the peg is over it (perceived planar
    error below its tolerance, for a short while); when it feels a contact force it lifts
    the peg, shifts its estimate and tries again, up to ``retries`` times. On the axes the
    agent drives, its plane commands are ignored by the session; it then waits, lowered
    axis held, until the agent brings the peg over a hole.

    Parameters
    ----------
    rig : Rig
    names : sequence of str
        The model's DOF names (must contain the rig's axes).
    subject : Subject
    rest_height : float
        Height above the surface at which the operator carries the peg (model units).
    force_threshold : float
        Contact force (N) the operator reacts to.
    """

    def __init__(self, rig: Rig, names: Sequence[str], subject: Subject, rest_height: float = 40.0,
                 force_threshold: float = 0.5) -> None:
        names = list(names)
        try:
            self._ia, self._ib = names.index(rig.plane_axes[0]), names.index(rig.plane_axes[1])
            self._iy = names.index(rig.insert_axis)
        except ValueError:
            raise TeleprimError(f"operator: the model's DOFs {names} lack the rig's axes") from None
        self.rig = rig
        self.subject = subject
        self.rest = rig.plate_height + float(rest_height)
        self.force_threshold = float(force_threshold)
        self.n = len(names)

    #: Correlation time (s) of the perception error: a person's misjudgement drifts slowly.
    NOISE_TIME = 0.5
    #: Perceived planar speed (model units/s) below which the peg counts as settled.
    SETTLED_SPEED = 5.0

    def reset(self, position: np.ndarray, rng: np.random.Generator | None = None,
              controls_plane: bool = True) -> None:
        """Start a trial at ``position``.

        ``controls_plane=False`` (a shared mode: the agent drives the plane axes) changes
        when the operator lowers the peg: once the peg it sees has settled near the hole,
        within its tolerance plus its own perception error, since it cannot correct the
        plane position itself.
        """
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.controls_plane = bool(controls_plane)
        self._noise = self.rng.normal(0, self.subject.noise, 2)
        self._prev_seen: np.ndarray | None = None
        self._speed = 1e3  # unknown yet: "moving"
        self.hole = 0
        self.attempt = 0
        self.state = "approach"
        self.timer = 0.0
        self.offset = np.zeros(2)  # the operator's correction of its own estimate
        self.missed: list[int] = []
        steps = max(1, int(round(self.subject.delay / 1e-3)))
        self._seen: deque[np.ndarray] = deque([np.asarray(position, float).copy()] * steps, maxlen=steps)
        self._last_t = 0.0
        self._finished = False

    def _perceived(self, dt: float) -> np.ndarray:
        # Ornstein-Uhlenbeck perception error around the subject's bias.
        a = dt / self.NOISE_TIME
        self._noise += -a * self._noise + self.subject.noise * np.sqrt(2 * a) * self.rng.normal(0, 1, 2)
        p = self._seen[0]
        plane = np.array([p[self._ia], p[self._ib]]) + self.subject.bias + self._noise
        return np.array([plane[0], plane[1], p[self._iy]])

    def command(self, t: float, position: np.ndarray, force: float = 0.0) -> np.ndarray:
        """Velocity the operator commands now, array shape (n_dofs,)."""
        dt = max(t - self._last_t, 1e-6)
        self._last_t = t
        self._seen.append(np.asarray(position, float).copy())
        sub = self.subject
        seen = self._perceived(dt)
        # How fast the peg it sees moves in the plane (low-passed over ~50 ms).
        p0 = self._seen[0]
        plane = np.array([p0[self._ia], p0[self._ib]])
        if self._prev_seen is not None:
            speed = float(np.hypot(*(plane - self._prev_seen))) / dt
            self._speed += min(dt / 0.05, 1.0) * (speed - self._speed)
        self._prev_seen = plane
        v = np.zeros(self.n)
        if self._finished:
            return v
        target = self.rig.holes[self.hole] if self.hole < self.rig.n_holes else self.rig.holes[0]
        err = target + self.offset - seen[:2]
        y = seen[2]
        bottom = self.rig.plate_height - sub.depth
        if self.state == "approach":
            # Lift to carrying height, move over the target; lower when it looks right.
            v[self._iy] = np.clip(3.0 * (self.rest - y), -sub.descend_speed, sub.descend_speed)
            dist = float(np.hypot(*err))
            plane = err / dist * min(sub.speed, 4.0 * dist) if dist > 1e-9 else np.zeros(2)
            v[self._ia], v[self._ib] = plane
            if self.controls_plane:
                believes = dist < sub.tolerance
            else:
                reach = sub.tolerance + float(np.hypot(*sub.bias)) + 2.0 * sub.noise
                believes = dist < reach and self._speed < self.SETTLED_SPEED
            if believes:
                self.timer += dt
                if self.timer > 0.1 and self.hole < self.rig.n_holes:
                    self.state, self.timer = "descend", 0.0
                elif self.timer > 0.1:
                    self._finished = True  # back above the first hole: the cycle is done
            else:
                self.timer = 0.0
        elif self.state == "descend":
            v[self._iy] = -sub.descend_speed
            v[self._ia], v[self._ib] = 2.0 * err  # small corrections while going down
            if force > self.force_threshold and y > bottom + 2.0:
                # Felt the plate: lift, and guess the hole lies the other way.
                self.attempt += 1
                self.offset = self.offset + self.rng.normal(0, 1.5, 2)
                self.state = "lift" if self.attempt < sub.retries else "giveup"
            elif y <= bottom:
                self.state, self.timer = "dwell", 0.0
        elif self.state == "dwell":
            self.timer += dt
            if self.timer >= sub.dwell:
                self.state = "retract"
        elif self.state in ("lift", "retract", "giveup"):
            v[self._iy] = sub.descend_speed
            if y >= self.rest - 2.0:
                if self.state == "lift":
                    self.state = "approach"
                else:
                    if self.state == "giveup":
                        self.missed.append(self.hole)
                    self.hole += 1
                    self.attempt, self.offset = 0, np.zeros(2)
                    self.state, self.timer = "approach", 0.0
        return v

    def done(self, t: float) -> bool:  # noqa: ARG002
        return self._finished


def load_operator(path) -> Demo:
    """A recording to replay (CSV or NPZ, as for demonstrations)."""
    from teleprim.data.demos import load_demo

    return load_demo(path)


__all__ = ["REPLAY_GAIN", "ReactiveOperator", "ReplayOperator", "Subject", "load_operator"]

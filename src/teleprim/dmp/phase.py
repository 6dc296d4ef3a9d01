"""Canonical systems (the DMP clock), discrete and rhythmic, as interchangeable objects.

Both map between the phase ``s`` and the *progress* ``u`` in [0, 1], the fraction of the
reference demonstration's duration that the clock has run at the learned pace. Progress is
the common, kind-independent coordinate that alignment and evaluation work in.

Callers ask the phase object what differs between kinds (is it circular, where does the
movement end, how is a phase wrapped, which way does it run) instead of comparing its
``kind``; ``kind`` is the name in model files. :data:`PHASES` maps that name to the class
(:func:`make_phase`, :func:`phase_from_dict`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from teleprim.errors import ArgumentError
from teleprim.numerics.constants import TWO_PI

#: A phase or progress: one value or an array of them (the methods below take either).
ArrayOrFloat = float | np.ndarray


class Phase(ABC):
    """A canonical system: the DMP's clock.

    Subclasses must implement :meth:`from_progress`, :meth:`to_progress`, :meth:`rate`,
    :meth:`advance`, :meth:`wrap`, :meth:`limit`, :meth:`end`, :meth:`progress_along` and
    :meth:`to_dict` and the class method ``_from_checked`` (the phase of a file's entry
    whose kind, keys and duration are checked), and set the class attributes below; they are frozen dataclasses with a
    ``duration`` (seconds at ``tau = 1``).

    Attributes
    ----------
    kind : str
        Name in model files (``dmp.phase.kind``).
    circular : bool
        The phase is an angle: the GMM treats it as circular, a movement is a cycle.
    start : float
        Phase at the start of the movement.
    direction : float
        Sign of ``ds/dt`` at ``tau > 0``.
    default_encoding : str
        The final encoding :func:`teleprim.learning.learn.learn` uses unless told
        (``"tiled"`` needs a phase that does not wrap).
    parameters : tuple of str
        The class's own parameters besides ``duration`` (:func:`make_phase` passes them on).
    keys : tuple of str
        The keys of :meth:`to_dict` (a file's phase may have no others).
    """

    duration: float
    kind: str
    circular: bool
    start: float
    direction: ClassVar[float]
    default_encoding: ClassVar[str]
    parameters: ClassVar[tuple[str, ...]]
    keys: ClassVar[tuple[str, ...]]

    @abstractmethod
    def from_progress(self, u: ArrayOrFloat) -> Any:
        """Phase after a fraction ``u`` of the movement, array of the shape of ``u``."""

    @abstractmethod
    def to_progress(self, s: ArrayOrFloat) -> Any:
        """Fraction of the movement at phase ``s``, array of the shape of ``s``."""

    @abstractmethod
    def rate(self, s: float, tau: float = 1.0) -> float:
        """``ds/dt`` at phase ``s``."""

    @abstractmethod
    def advance(self, s: ArrayOrFloat, dt: ArrayOrFloat, tau: float = 1.0) -> Any:
        """Phase after ``dt`` seconds (exact solution of the canonical system)."""

    @abstractmethod
    def wrap(self, s: Any) -> Any:
        """``s`` (a float or an array) in the phase's own range, as reported and stored."""

    @abstractmethod
    def limit(self, s: float) -> float:
        """A clock at ``s`` held where the model has data (it does not run past the end)."""

    @abstractmethod
    def end(self, s0: float) -> float:
        """Phase at which a movement started at ``s0`` is over."""

    @abstractmethod
    def progress_along(self, s: np.ndarray) -> np.ndarray:
        """Progress of consecutive phases along one demo, shape (n,) like ``s``.

        A circular phase is unwrapped along the sequence first, so its progress may run
        past 1 (or backwards) where the phases do.
        """

    @abstractmethod
    def to_dict(self) -> dict:
        """The phase's entry in a model file (``dmp.phase``)."""

    def steady_rate(self, tau: float = 1.0) -> float | None:
        """``ds/dt`` where it is the same at every phase, so that :meth:`advance` is ``s +
        steady_rate(tau) * dt`` to the bit and :meth:`limit` leaves ``s`` as it is (a compiled
        loop's learned-rate clock, :meth:`teleprim.sharing.agents.HumanSynchronized.compiled_cycles`);
        None where the rate depends on ``s``."""
        return None

    def progress_samples(self, n: int) -> np.ndarray:
        """``n`` evenly spaced progress values covering the movement once, shape (n,).

        A cycle's end is its start, so a circular phase leaves it out.
        """
        return np.linspace(0.0, 1.0, n, endpoint=not self.circular)


@dataclass(frozen=True)
class DiscretePhase(Phase):
    """``ds/dt = -tau * alpha_s * s``: ``s`` decays from 1 towards 0.

    Parameters
    ----------
    duration : float
        Seconds the learned movement takes at ``tau = 1``.
    s_end : float
        Phase reached after ``duration``; fixes ``alpha_s = -ln(s_end) / duration``.
    """

    duration: float
    s_end: float = 0.01
    kind: str = "discrete"
    circular: bool = False
    start: float = 1.0
    direction: ClassVar[float] = -1.0
    default_encoding: ClassVar[str] = "tiled"
    parameters: ClassVar[tuple[str, ...]] = ("s_end",)
    keys: ClassVar[tuple[str, ...]] = ("kind", "duration", "s_end")

    @property
    def alpha_s(self) -> float:
        return -math.log(self.s_end) / self.duration

    def from_progress(self, u: ArrayOrFloat) -> Any:
        """Phase after a fraction ``u`` of the duration: ``s_end ** u``."""
        return np.power(self.s_end, np.asarray(u, dtype=float))

    def to_progress(self, s: ArrayOrFloat) -> Any:
        """Inverse of :meth:`from_progress`; phases above 1 or below 0 are clipped."""
        s = np.clip(np.asarray(s, dtype=float), 1e-300, 1.0)
        return np.log(s) / math.log(self.s_end)

    def rate(self, s: float, tau: float = 1.0) -> float:
        """``ds/dt`` at phase ``s``."""
        return -tau * self.alpha_s * s

    def advance(self, s: ArrayOrFloat, dt: ArrayOrFloat, tau: float = 1.0) -> Any:
        """Phase after ``dt`` seconds (exact solution of the canonical system)."""
        return s * math.exp(-tau * self.alpha_s * dt)

    def wrap(self, s: Any) -> Any:
        """``s`` unchanged: a discrete phase does not wrap."""
        return s

    def limit(self, s: float) -> float:
        """``s``, or ``s_end`` once the clock has passed it (the GMM has no data beyond)."""
        return max(s, self.s_end)

    def end(self, s0: float) -> float:
        """``s_end``, wherever the movement started."""
        return self.s_end

    def progress_along(self, s: np.ndarray) -> np.ndarray:
        """:meth:`to_progress` of each phase."""
        return self.to_progress(s)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "duration": self.duration, "s_end": self.s_end}

    @classmethod
    def _from_checked(cls, d: dict, duration: float) -> DiscretePhase:
        s_end = _real(d.get("s_end", 0.01))
        if s_end is None or not MIN_S_END <= s_end < 1:
            raise ArgumentError(f"s_end must be a number in [{MIN_S_END:g}, 1), got {d.get('s_end')!r}")
        return cls(duration=duration, s_end=s_end)


@dataclass(frozen=True)
class RhythmicPhase(Phase):
    """``ds/dt = tau * omega``: ``s`` runs from 0 to 2π over one cycle.

    Parameters
    ----------
    duration : float
        Seconds one cycle takes at ``tau = 1``; ``omega = 2π / duration``.
    """

    duration: float
    kind: str = "rhythmic"
    circular: bool = True
    start: float = 0.0
    direction: ClassVar[float] = 1.0
    default_encoding: ClassVar[str] = "em"
    parameters: ClassVar[tuple[str, ...]] = ()
    keys: ClassVar[tuple[str, ...]] = ("kind", "duration")

    @property
    def omega(self) -> float:
        return TWO_PI / self.duration

    def from_progress(self, u: ArrayOrFloat) -> Any:
        """Phase after a fraction ``u`` of a cycle, unwrapped (``u = 1`` gives 2π)."""
        return TWO_PI * np.asarray(u, dtype=float)

    def to_progress(self, s: ArrayOrFloat) -> Any:
        """Fraction of a cycle, for phases wrapped into ``[0, 2π)``."""
        return np.mod(np.asarray(s, dtype=float), TWO_PI) / TWO_PI

    def rate(self, s: float, tau: float = 1.0) -> float:
        return tau * self.omega

    def advance(self, s: ArrayOrFloat, dt: ArrayOrFloat, tau: float = 1.0) -> Any:
        """Phase after ``dt`` seconds, unwrapped."""
        return s + tau * self.omega * dt

    def steady_rate(self, tau: float = 1.0) -> float:
        """``tau omega``: :meth:`advance` is ``s + tau omega dt`` (evaluated left to right:
        ``(tau omega) dt``)."""
        return tau * self.omega

    def wrap(self, s: Any) -> Any:
        """``s`` wrapped into ``[0, 2π)``."""
        return np.mod(s, TWO_PI)

    def limit(self, s: float) -> float:
        """``s`` unchanged: a cycle has no end to stop at."""
        return s

    def end(self, s0: float) -> float:
        """One cycle after ``s0``, unwrapped."""
        return s0 + TWO_PI

    def progress_along(self, s: np.ndarray) -> np.ndarray:
        """Cycles run, unwrapped along the sequence, from the start's cycle."""
        s_un = np.unwrap(s)
        s_un -= TWO_PI * np.floor(s_un[0] / TWO_PI)
        return s_un / TWO_PI

    def to_dict(self) -> dict:
        return {"kind": self.kind, "duration": self.duration}

    @classmethod
    def _from_checked(cls, d: dict, duration: float) -> RhythmicPhase:
        return cls(duration=duration)


#: The canonical systems by their name in model files; ``make_phase`` and
#: ``phase_from_dict`` look kinds up here.
PHASES: dict[str, type[DiscretePhase | RhythmicPhase]] = {
    "rhythmic": RhythmicPhase, "discrete": DiscretePhase}

KINDS = tuple(PHASES)


def phase_class(kind: str) -> type[DiscretePhase | RhythmicPhase]:
    """The canonical system named ``kind``.

    Raises
    ------
    ValueError
        For an unknown kind, listing the known ones.
    """
    try:
        return PHASES[kind]
    except (KeyError, TypeError):
        raise ArgumentError(f"unknown kind {kind!r}; choose one of {', '.join(KINDS)}") from None


def make_phase(kind: str, duration: float, **kwargs: float) -> Phase:
    """Canonical system of ``kind`` (``"rhythmic"`` or ``"discrete"``).

    ``kwargs`` are the class's own parameters (a discrete phase's ``s_end``); a kind
    without them ignores them.
    """
    cls = phase_class(kind)
    # Any: the classes' own parameters are typed in their signatures, not here.
    own: dict[str, Any] = {k: v for k, v in kwargs.items() if k in cls.parameters}
    return cls(duration=float(duration), **own)


#: Longest duration of a canonical system, seconds (11.6 days): longer is not a movement, and
#: a rollout's step count grows with it.
MAX_DURATION = 1e6
#: Shortest duration, seconds: below, the clock's rate (2π / duration) is no movement either
#: and a denormal duration makes it infinite.
MIN_DURATION = 1e-3
#: Smallest ``s_end`` of a discrete phase: ``alpha_s = -ln(s_end) / duration`` stays below
#: 28 / duration.
MIN_S_END = 1e-12


def _real(v: object) -> float | None:
    """``v`` as a finite float if it is a real number (not a boolean, not a string)."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float range
        return None
    return x if math.isfinite(x) else None


def phase_from_dict(d: dict) -> Phase:
    """The canonical system of :meth:`DiscretePhase.to_dict` / :meth:`RhythmicPhase.to_dict`.

    Raises
    ------
    ValueError
        Naming the key at fault: an unknown kind or key, a duration that is not a number
        in ``[MIN_DURATION, MAX_DURATION]`` seconds, an ``s_end`` outside
        ``[MIN_S_END, 1)``.
    """
    if not isinstance(d, dict):
        raise TypeError("a phase must be a dict with kind and duration")
    kind = d.get("kind")
    if not isinstance(kind, str) or kind not in PHASES:
        raise ArgumentError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    cls = PHASES[kind]
    unknown = sorted(str(k) for k in d if k not in cls.keys)
    if unknown:
        raise ArgumentError(f"unknown key {unknown[0]!r} for a {kind} phase (known: {', '.join(cls.keys)})")
    duration = _real(d.get("duration"))
    if duration is None or not MIN_DURATION <= duration <= MAX_DURATION:
        raise ArgumentError(f"duration must be a number in [{MIN_DURATION:g}, {MAX_DURATION:g}] s, "
                         f"got {d.get('duration')!r}")
    return cls._from_checked(d, duration)

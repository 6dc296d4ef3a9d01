"""Canonical systems (the DMP clock), discrete and rhythmic, as interchangeable objects.

Both map between the phase ``s`` and the *progress* ``u`` in [0, 1], the fraction of the
reference demonstration's duration that the clock has run at the learned pace. Progress is
the common, kind-independent coordinate that alignment and evaluation work in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from teleprim.numerics.constants import TWO_PI


@dataclass(frozen=True)
class DiscretePhase:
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

    @property
    def alpha_s(self) -> float:
        return -math.log(self.s_end) / self.duration

    def from_progress(self, u: np.ndarray) -> np.ndarray:
        """Phase after a fraction ``u`` of the duration: ``s_end ** u``."""
        return np.power(self.s_end, np.asarray(u, dtype=float))

    def to_progress(self, s: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`from_progress`; phases above 1 or below 0 are clipped."""
        s = np.clip(np.asarray(s, dtype=float), 1e-300, 1.0)
        return np.log(s) / math.log(self.s_end)

    def rate(self, s: float, tau: float = 1.0) -> float:
        """``ds/dt`` at phase ``s``."""
        return -tau * self.alpha_s * s

    def advance(self, s: float, dt: float, tau: float = 1.0) -> float:
        """Phase after ``dt`` seconds (exact solution of the canonical system)."""
        return s * math.exp(-tau * self.alpha_s * dt)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "duration": self.duration, "s_end": self.s_end}


@dataclass(frozen=True)
class RhythmicPhase:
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

    @property
    def omega(self) -> float:
        return TWO_PI / self.duration

    def from_progress(self, u: np.ndarray) -> np.ndarray:
        """Phase after a fraction ``u`` of a cycle, unwrapped (``u = 1`` gives 2π)."""
        return TWO_PI * np.asarray(u, dtype=float)

    def to_progress(self, s: np.ndarray) -> np.ndarray:
        """Fraction of a cycle, for phases wrapped into ``[0, 2π)``."""
        return np.mod(np.asarray(s, dtype=float), TWO_PI) / TWO_PI

    def rate(self, s: float, tau: float = 1.0) -> float:
        return tau * self.omega

    def advance(self, s: float, dt: float, tau: float = 1.0) -> float:
        """Phase after ``dt`` seconds, unwrapped."""
        return s + tau * self.omega * dt

    def to_dict(self) -> dict:
        return {"kind": self.kind, "duration": self.duration}


Phase = DiscretePhase | RhythmicPhase

KINDS = ("rhythmic", "discrete")


def make_phase(kind: str, duration: float, **kwargs: float) -> Phase:
    """Canonical system of ``kind`` (``"rhythmic"`` or ``"discrete"``)."""
    if kind == "rhythmic":
        return RhythmicPhase(duration=float(duration))
    if kind == "discrete":
        return DiscretePhase(duration=float(duration), **kwargs)
    raise ValueError(f"unknown kind {kind!r}; choose one of {', '.join(KINDS)}")


#: Longest duration of a canonical system, seconds (11.6 days): longer is not a movement, and
#: a rollout's step count grows with it.
MAX_DURATION = 1e6
#: Shortest duration, seconds: below, the clock's rate (2π / duration) is no movement either
#: and a denormal duration makes it infinite.
MIN_DURATION = 1e-3
#: Smallest ``s_end`` of a discrete phase: ``alpha_s = -ln(s_end) / duration`` stays below
#: 28 / duration.
MIN_S_END = 1e-12

_KEYS = {"rhythmic": ("kind", "duration"), "discrete": ("kind", "duration", "s_end")}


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
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    unknown = sorted(str(k) for k in d if k not in _KEYS[kind])
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} for a {kind} phase (known: {', '.join(_KEYS[kind])})")
    duration = _real(d.get("duration"))
    if duration is None or not MIN_DURATION <= duration <= MAX_DURATION:
        raise ValueError(f"duration must be a number in [{MIN_DURATION:g}, {MAX_DURATION:g}] s, "
                         f"got {d.get('duration')!r}")
    if kind == "rhythmic":
        return RhythmicPhase(duration=duration)
    s_end = _real(d.get("s_end", 0.01))
    if s_end is None or not MIN_S_END <= s_end < 1:
        raise ValueError(f"s_end must be a number in [{MIN_S_END:g}, 1), got {d.get('s_end')!r}")
    return DiscretePhase(duration=duration, s_end=s_end)

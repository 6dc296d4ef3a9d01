"""The paper's hard case: teleoperated peg-in-hole demos whose sub-motions differ.

:mod:`teleprim.data.synth` draws demos that all perform the same 19 segments with their own
timing and geometry, so every demo's sub-motions have a counterpart in every other demo and
DTW never has to match a motion that another demo does not make. The paper's teleoperated
demos (Sec. 4.1, Figs. 2 and 4a-d: a camera with perspective distortion and no depth, so the
operator misjudges where the peg is) are less consistent than that, and the inconsistency is
what it says makes DTW pre-alignment fail (Fig. 4e-f). This generator adds the
inconsistencies the paper names, on top of the base generator's timing variance
(per-segment speeds, warps, a speed trend, hesitations):

* **missed first attempts** — with probability ``P_MISS`` per hole, the first descent lands
  beside the hole (``MISS_OFFSET`` mm from its centre, outside the clearance), touches the
  plate, lifts ``MISS_LIFT`` mm, re-centres over the hole and descends again;
* **skipped dwells** — with probability ``P_SKIP`` per dwell, the hold at the bottom of a
  hole or the line-up above it lasts only ``SKIPPED_DWELL`` s;
* **carrying heights that change from hole to hole** — drawn independently per hole in
  ``HEIGHT_RANGE`` (the base generator: one height per demo, a few mm per hole);
* **overshoots and corrections** — with probability ``P_OVERSHOOT`` a travel overshoots the
  hole by ``TRAVEL_OVERSHOOT`` mm along its direction and comes back, and a withdrawal
  overshoots its carrying height by ``LIFT_OVERSHOOT`` mm and settles back.

**Ground truth.** The true progress ``u`` along the nominal timeline is held while the
operator retries or corrects: a missed attempt (down beside the hole, up, re-centring) and
a correction happen at the progress where the nominal motion would have continued (the end
of the line-up before the descent; the end of the travel or withdrawal), so the demos' mean
at equal true progress is the intended path and the retries are excursions from it. The
retries are listed per demo (:class:`Retry`), so tests can check that the progress stands
still during each of them while the peg moves.

**Parameters are fixed from the paper, not tuned.** The paper gives no rates, only the kinds
of inconsistency and that its four demos show them (Fig. 4a-d: several retries per demo,
carrying heights that differ hole to hole). The values below were set from that description
and from the rig's geometry (a miss must land outside the 4 mm clearance on the plate;
overshoots of a few peg diameters) before any method was run on these data, and were not
changed after seeing results (``bench/hardcase.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from teleprim.data.demos import Demo
from teleprim.data.synth import (
    HOLES,
    NAMES,
    NOISE_STD,
    NOMINAL_BOTTOM,
    NOMINAL_DURATION,
    SEGMENT_FACTOR_RANGE,
    TREND,
    SynthDataset,
    _bump,
    _disk,
    _durations,
    _hesitation_clock,
    _min_jerk,
    _warp,
    nominal_path,
    segment_boundaries,
    segments,
    synth_rig,
)
from teleprim.errors import TeleprimError
from teleprim.numerics.constants import TWO_PI
from teleprim.task.rig import evaluate_path

#: Probability, per hole, that the first descent lands beside the hole.
P_MISS = 0.3
#: Planar distance (mm) of a missed attempt from the hole centre: outside the rig's 4 mm
#: clearance (hole radius 6 − peg radius 2), on the plate.
MISS_OFFSET = (5.5, 10.0)
#: How far (mm) the peg presses below the plate surface when it touches down beside the hole.
MISS_PRESS = (0.5, 1.0)
#: Height (mm) above the plate to which the peg lifts after a missed attempt.
MISS_LIFT = (4.0, 12.0)
#: Probability, per dwell (hold at the bottom, line-up above a hole), that it is skipped.
P_SKIP = 0.3
#: Duration (s) of a skipped dwell, before the demo's global speed scaling.
SKIPPED_DWELL = 0.05
#: Carrying height (mm) above each hole, drawn independently per hole.
HEIGHT_RANGE = (15.0, 50.0)
#: Probability of an overshoot on each travel's arrival and on each withdrawal.
P_OVERSHOOT = 0.4
#: Overshoot (mm) of a travel past the hole, along the travel direction.
TRAVEL_OVERSHOOT = (4.0, 12.0)
#: Overshoot (mm) of a withdrawal above its carrying height.
LIFT_OVERSHOOT = (4.0, 12.0)
#: Nominal durations (s) of the extra motions, before per-motion speed factors.
RETRY_DURATION = {"miss": 1.0, "lift": 0.5, "recentre": 0.5, "correct": 0.5, "settle": 0.4}
_MAX_ATTEMPTS = 50


@dataclass(frozen=True)
class Retry:
    """One extra motion of a demo, during which its true progress is held.

    Attributes
    ----------
    kind : str
        ``"miss"`` (descent beside the hole to the plate), ``"lift"``, ``"recentre"``,
        ``"correct"`` (back from a travel overshoot) or ``"settle"`` (down from a lift
        overshoot).
    hole : int
    t_start, t_end : float
        Demo time (s) of the motion's start and end.
    progress : float
        The true progress held throughout.
    """

    kind: str
    hole: int
    t_start: float
    t_end: float
    progress: float


@dataclass(frozen=True, eq=False)
class HardDataset(SynthDataset):
    """A :class:`~teleprim.data.synth.SynthDataset` with each demo's retries.

    Attributes
    ----------
    retries : list of list of Retry
        Per demo, its extra motions in time order.
    missed : list of array of bool, each shape (n_holes,)
        Per demo, which holes had a missed first attempt.
    skipped : list of list of (str, int)
        Per demo, the skipped dwells as (kind, hole), kind ``"hold"`` or ``"lineup"``.
    heights : list of array, each shape (n_holes,)
        Per demo, the carrying height above each hole (mm).
    """

    retries: list[list[Retry]]
    missed: list[np.ndarray]
    skipped: list[list[tuple[str, int]]]
    heights: list[np.ndarray]


@dataclass
class _Piece:
    kind: str
    hole: int
    A: np.ndarray  # (3,) start
    B: np.ndarray  # (3,) end
    duration: float
    u0: float
    u1: float
    arc: float = 0.0

    @property
    def retry(self) -> bool:
        return self.kind in RETRY_DURATION


def _pieces(rng: np.random.Generator) -> tuple[list[_Piece], dict]:
    """The demo's motions in order, with their nominal durations and true progress."""
    segs = segments()
    U = segment_boundaries()
    n_holes = len(HOLES)
    mid = 0.5 * (U[:-1] + U[1:])
    trend = np.exp(rng.uniform(-TREND, TREND) * (mid - 0.5))

    heights = rng.uniform(*HEIGHT_RANGE, n_holes)
    bottoms = rng.uniform(NOMINAL_BOTTOM - 2.0, NOMINAL_BOTTOM + 2.0, n_holes)
    centre = _disk(rng, 1.0, n_holes)
    missed = rng.uniform(size=n_holes) < P_MISS

    def above(k: int, y: float, off: np.ndarray | None = None) -> np.ndarray:
        xz = HOLES[k] + (0.0 if off is None else off)
        return np.array([xz[0], y, xz[1]])

    def factor() -> float:
        return float(rng.uniform(*SEGMENT_FACTOR_RANGE))

    pieces: list[_Piece] = []
    skipped: list[tuple[str, int]] = []
    cur = above(0, heights[0])
    for i, (kind, k) in enumerate(segs):
        u0, u1 = float(U[i]), float(U[i + 1])
        d = NOMINAL_DURATION[kind] * factor() * trend[i]
        if kind == "descend":
            if missed[k]:
                r = rng.uniform(*MISS_OFFSET)
                a = rng.uniform(0, TWO_PI)
                off = r * np.array([math.cos(a), math.sin(a)])
                touch = above(k, -rng.uniform(*MISS_PRESS), off)
                lifted = above(k, rng.uniform(*MISS_LIFT), off)
                for name, B in (("miss", touch), ("lift", lifted), ("recentre", above(k, lifted[1]))):
                    pieces.append(_Piece(name, k, cur, B, RETRY_DURATION[name] * factor(), u0, u0))
                    cur = B
            B = above(k, bottoms[k], centre[k])
        elif kind in ("hold", "lineup"):
            B = cur
            if rng.uniform() < P_SKIP:
                d = SKIPPED_DWELL
                skipped.append((kind, k))
        elif kind == "withdraw":
            B = above(k, heights[k], centre[k])
            if rng.uniform() < P_OVERSHOOT:
                over = B + np.array([0.0, rng.uniform(*LIFT_OVERSHOOT), 0.0])
                pieces.append(_Piece(kind, k, cur, over, d, u0, u1))
                pieces.append(_Piece("settle", k, over, B, RETRY_DURATION["settle"] * factor(), u1, u1))
                cur = B
                continue
        else:  # travel to hole k (back above hole 0 at the end)
            B = above(k, heights[k])
            arc = rng.uniform(0.0, 8.0)
            if rng.uniform() < P_OVERSHOOT:
                direction = (B - cur) * np.array([1.0, 0.0, 1.0])
                direction /= max(np.linalg.norm(direction), 1e-9)
                over = B + rng.uniform(*TRAVEL_OVERSHOOT) * direction
                pieces.append(_Piece(kind, k, cur, over, d, u0, u1, arc))
                pieces.append(_Piece("correct", k, over, B, RETRY_DURATION["correct"] * factor(), u1, u1))
                cur = B
                continue
            pieces.append(_Piece(kind, k, cur, B, d, u0, u1, arc))
            cur = B
            continue
        pieces.append(_Piece(kind, k, cur, B, d, u0, u1))
        cur = B
    return pieces, {"missed": missed, "skipped": skipped, "heights": heights}


def _one_hard_demo(rng: np.random.Generator, duration: float, rate: float, label: str):
    """One demo lasting about ``duration`` s plus its retries; returns demo, progress, info."""
    pieces, info = _pieces(rng)
    P = len(pieces)
    D = np.array([p.duration for p in pieces])
    nominal_part = D[[not p.retry for p in pieces]].sum()
    # Retries add time: the nominal motions keep the duration the base generator gives them.
    duration *= D.sum() / nominal_part
    a1, a2 = rng.uniform(-0.35, 0.35, P), rng.uniform(-0.35, 0.35, P)

    # Hesitations as in the base generator: the clock stops smoothly, the first mid-travel.
    travel = [i for i, p in enumerate(pieces) if p.kind == "travel"]
    D, starts, t, tau = _hesitation_clock(rng, D, duration, rate, travel)
    idx = np.clip(np.searchsorted(starts, tau, side="right") - 1, 0, P - 1)
    w = _warp(np.clip((tau - starts[idx]) / D[idx], 0.0, 1.0), a1[idx], a2[idx])
    A = np.stack([p.A for p in pieces])
    B = np.stack([p.B for p in pieces])
    u0 = np.array([p.u0 for p in pieces])
    u1 = np.array([p.u1 for p in pieces])
    arc = np.array([p.arc for p in pieces])
    X = A[idx] + (B[idx] - A[idx]) * _min_jerk(w)[:, None]
    X[:, 1] += arc[idx] * _bump(w)
    u = np.maximum.accumulate(np.clip(u0[idx] + (u1[idx] - u0[idx]) * w, 0.0, 1.0))
    u[-1] = 1.0

    # Slow x/z drift mid-travel, as in the base generator.
    on_travel = np.isin(idx, travel)
    phase = t / t[-1]
    for col in (0, 2):
        amp, ph = rng.uniform(0.8, 2.0, 2), rng.uniform(0, TWO_PI, 2)
        drift = amp[0] * np.sin(TWO_PI * phase + ph[0]) + amp[1] * np.sin(4 * np.pi * phase + ph[1])
        X[:, col] += np.where(on_travel, _bump(w), 0.0) * drift
    X += rng.normal(0.0, NOISE_STD, X.shape)

    # Piece i covers the samples whose active clock is in [starts[i], starts[i + 1]].
    def first(active: float) -> float:
        return float(t[min(int(np.searchsorted(tau, active, side="left")), len(t) - 1)])

    def last(active: float) -> float:
        return float(t[max(int(np.searchsorted(tau, active, side="right")) - 1, 0)])

    retries = [Retry(p.kind, p.hole, first(starts[i]), last(starts[i + 1]), p.u0)
               for i, p in enumerate(pieces) if p.retry]
    return Demo(t=t, X=X, names=NAMES, source=label), u, {**info, "retries": retries}


def synthesize_hard(n_demos: int = 4, seed: int = 0, rate: float = 100.0) -> HardDataset:
    """Generate inconsistent teleoperated demos of the peg-in-hole cycle (the paper's hard case).

    Parameters
    ----------
    n_demos : int
        At least 1.
    seed : int
        Seed of ``numpy.random.default_rng``; the result is deterministic for a seed.
    rate : float
        Sampling rate in Hz, at least 10.

    Returns
    -------
    HardDataset
        Every demo inserts all four holes in order; its only plate contacts are its missed
        attempts, one contact episode each (checked with
        :func:`teleprim.task.rig.evaluate_path`; a demo that fails is redrawn).

    Raises
    ------
    TeleprimError
        If ``n_demos < 1`` or ``rate`` is not a number of at least 10.
    """
    if isinstance(n_demos, bool) or not isinstance(n_demos, (int, np.integer)) or n_demos < 1:
        raise TeleprimError(f"n_demos must be an integer of at least 1, got {n_demos!r}")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate >= 10:
        raise TeleprimError(f"rate must be a number of at least 10 Hz, got {rate!r}")
    rng = np.random.default_rng(seed)
    rig = synth_rig()
    demos, progress, infos = [], [], []
    for i, duration in enumerate(_durations(rng, int(n_demos))):
        label = f"synth-hard-{i:02d}"
        for _ in range(_MAX_ATTEMPTS):
            demo, u, info = _one_hard_demo(rng, float(duration), float(rate), label)
            rep = evaluate_path(rig, demo.names, demo.X, demo.t)
            if rep.holes_inserted == tuple(range(len(HOLES))) and rep.collisions == int(info["missed"].sum()):
                break
        else:  # by construction this does not happen; if it does, the generator is broken
            raise RuntimeError(f"{label}: no valid demonstration in {_MAX_ATTEMPTS} attempts")
        demos.append(demo)
        progress.append(u)
        infos.append(info)
    return HardDataset(demos=demos, progress=progress, rig=rig, nominal=nominal_path(),
                       seed=int(seed), retries=[f["retries"] for f in infos],
                       missed=[f["missed"] for f in infos], skipped=[f["skipped"] for f in infos],
                       heights=[f["heights"] for f in infos])

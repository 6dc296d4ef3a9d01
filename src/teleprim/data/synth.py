"""Synthetic teleoperated demonstrations of the paper's peg-in-hole task, with ground truth.

The task (Sec. 4.1 of the paper): a plate with four holes under the slave; one cycle
inserts the peg into the four holes in clockwise order, starting and ending above the same
hole. Positions are x, y, z in mm (y is the insertion axis, the plate top is at y = 0),
time in s, sampled at 100 Hz by default.

Rig and order
    Holes 0..3 at (x, z) = (-40, -30), (40, -30), (40, 30), (-40, 30), visited 0 → 1 → 2 → 3
    → back above 0. Seen from above the plate (from +y, looking down; in a right-handed
    frame x then points right and z toward the bottom of the view) that order is clockwise;
    in a plot with x right and z up it is counter-clockwise.

Nominal timeline (19 segments, 17.9 s nominal)
    hole 0: descend, hold, withdraw; then for holes 1, 2, 3: travel, line up, descend,
    hold, withdraw; then travel back above hole 0. Each segment moves between two
    waypoints with minimum-jerk (5th-order) interpolation, so velocity and acceleration
    are zero at every waypoint. The nominal progress ``u`` in [0, 1] is the position along
    this nominal timeline (nominal elapsed time / nominal total time).

Each demonstration follows the same segments with its own timing and geometry:

* temporal variance — a global speed per demo (stratified so that durations spread),
  per-segment speed factors 0.6–1.8, a smooth monotone time warp inside every segment,
  and 1–3 hesitations (progress constant for 0.3–1.5 s, with smooth stop and restart; the
  first one always mid-travel). The map from time to ``u`` is monotone and is the truth.
* spatial variance — travel height per demo (20–45 mm, a few mm per hole), an arc on each
  travel, an insertion depth around y = -15 and a slightly off-centre insertion, an aiming
  error on arrival above a hole that is corrected by a decaying (under-damped) lateral
  oscillation which settles to within 1.2 mm before the descent, a slow x/z drift during
  travel that vanishes near the holes, and 0.05 mm sensor noise.

Every demonstration inserts all four holes without collision (checked with
:func:`teleprim.task.rig.evaluate_path`; a demo that fails is redrawn). A time-normalised
mean of the demos does not: the phases of the demos drift apart in normalised time.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleprim.data.demos import Demo, resample
from teleprim.data.table import read_table
from teleprim.errors import TeleprimError
from teleprim.io import check_folder, staged_folder, write_csv, write_text
from teleprim.numerics.constants import TWO_PI
from teleprim.task.rig import Rig, evaluate_path

#: Hole centres (x, z) in mm, in visiting order.
HOLES = np.array([[-40.0, -30.0], [40.0, -30.0], [40.0, 30.0], [-40.0, 30.0]])
NAMES = ("x", "y", "z")
#: Nominal segment durations in s, by kind.
NOMINAL_DURATION = {"travel": 1.5, "lineup": 0.9, "descend": 1.0, "hold": 0.5, "withdraw": 0.8}
NOMINAL_TRAVEL_HEIGHT = 30.0
NOMINAL_BOTTOM = -15.0
#: Total demo durations (s) span this range across a dataset (a global speed per demo).
DURATION_RANGE = (9.0, 22.0)
SEGMENT_FACTOR_RANGE = (0.6, 1.8)
#: Largest log speed change from the start to the end of the cycle (see ``_one_demo``).
TREND = 1.0
HESITATION_RANGE = (0.3, 1.5)
#: Length of the smooth stop (and restart) of a hesitation, in s.
HESITATION_RAMP = 0.2
#: The line-up wobble must have decayed to this lateral offset (mm) when the descent starts.
SETTLED = 1.2
NOISE_STD = 0.05
NOMINAL_SAMPLES = 2001
#: Most progress files ``load_truth`` reads from one folder.
MAX_TRUTH_FILES = 10_000
_MAX_ATTEMPTS = 50

_README = (
    "progress_NN.csv: for every sample time t of demo_NN.csv, the ground-truth nominal "
    "progress u in [0, 1] along the nominal timeline (monotone; constant while the "
    "demonstrator hesitated).\n"
    "nominal.csv: the nominal path (u, x, y, z in mm) that every demo follows with its own "
    "timing and spatial variations; ../rig.json describes the plate and its holes.\n"
)


def segments() -> list[tuple[str, int]]:
    """The nominal timeline as (kind, hole) pairs; for "travel", hole is the destination.

    Returns
    -------
    list of (str, int), length 19
    """
    segs: list[tuple[str, int]] = [("descend", 0), ("hold", 0), ("withdraw", 0)]
    for k in range(1, len(HOLES)):
        segs += [("travel", k), ("lineup", k), ("descend", k), ("hold", k), ("withdraw", k)]
    segs.append(("travel", 0))
    return segs


def _min_jerk(v: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10v³ − 15v⁴ + 6v⁵ on [0, 1].

    Velocity and acceleration are zero at both ends, so segments join smoothly.
    """
    return v**3 * (10.0 + v * (-15.0 + 6.0 * v))


def _bump(v: np.ndarray) -> np.ndarray:
    """16 v²(1 − v)²: 0 with zero slope at both ends, 1 in the middle."""
    return 16.0 * v**2 * (1.0 - v) ** 2


@dataclass(frozen=True)
class _Geometry:
    """Per-demo (or nominal) shape parameters of the cycle."""

    heights: np.ndarray  # (n_holes,) travel height above each hole
    end_height: float
    bottoms: np.ndarray  # (n_holes,) y at the bottom of each insertion
    centre: np.ndarray  # (n_holes, 2) off-centre insertion offsets in x, z
    end_offset: np.ndarray  # (2,) x, z offset of the final point from above hole 0
    arcs: np.ndarray  # (n_segments,) y arc height on travels (0 elsewhere)


def _nominal_geometry() -> _Geometry:
    n, S = len(HOLES), len(segments())
    return _Geometry(
        heights=np.full(n, NOMINAL_TRAVEL_HEIGHT),
        end_height=NOMINAL_TRAVEL_HEIGHT,
        bottoms=np.full(n, NOMINAL_BOTTOM),
        centre=np.zeros((n, 2)),
        end_offset=np.zeros(2),
        arcs=np.zeros(S),
    )


def _waypoints(geo: _Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (x, y, z) of every segment.

    Returns
    -------
    A, B : arrays, shape (n_segments, 3)
    """

    def at(k: int, y: float, offset: np.ndarray | None = None) -> np.ndarray:
        xz = HOLES[k] + (0.0 if offset is None else offset)
        return np.array([xz[0], y, xz[1]])

    A, B = [], []
    for kind, k in segments():
        if kind == "descend":
            a, b = at(k, geo.heights[k]), at(k, geo.bottoms[k], geo.centre[k])
        elif kind == "hold":
            a = b = at(k, geo.bottoms[k], geo.centre[k])
        elif kind == "withdraw":
            a, b = at(k, geo.bottoms[k], geo.centre[k]), at(k, geo.heights[k], geo.centre[k])
        elif kind == "lineup":
            a = b = at(k, geo.heights[k])
        else:  # travel from the previous hole to hole k
            prev = (k - 1) % len(HOLES)
            a = at(prev, geo.heights[prev], geo.centre[prev])
            b = at(0, geo.end_height, geo.end_offset) if k == 0 else at(k, geo.heights[k])
        A.append(a)
        B.append(b)
    return np.asarray(A), np.asarray(B)


def segment_boundaries() -> np.ndarray:
    """Nominal progress at the segment boundaries, shape (n_segments + 1,)."""
    d = np.array([NOMINAL_DURATION[kind] for kind, _ in segments()])
    return np.concatenate([[0.0], np.cumsum(d)]) / d.sum()


def _locate(u: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment index and local fraction in [0, 1] of each progress value."""
    s = np.clip(np.searchsorted(U, u, side="right") - 1, 0, len(U) - 2)
    v = np.clip((u - U[s]) / (U[s + 1] - U[s]), 0.0, 1.0)
    return s, v


def _path(u: np.ndarray, geo: _Geometry) -> np.ndarray:
    """Positions along the cycle at progress ``u``, shape (len(u), 3)."""
    A, B = _waypoints(geo)
    s, v = _locate(np.asarray(u, float), segment_boundaries())
    X = A[s] + (B[s] - A[s]) * _min_jerk(v)[:, None]
    X[:, 1] += geo.arcs[s] * _bump(v)
    return X


def nominal_path(n: int = NOMINAL_SAMPLES) -> np.ndarray:
    """The nominal path, dense in progress.

    Returns
    -------
    array, shape (n, 4)
        Columns u, x, y, z.
    """
    u = np.linspace(0.0, 1.0, n)
    return np.column_stack([u, _path(u, _nominal_geometry())])


def synth_rig() -> Rig:
    """The rig of the synthetic task: 4 holes, radius 6, peg radius 2, depth 25, top at y = 0."""
    return Rig(holes=HOLES, plane_axes=("x", "z"), insert_axis="y", plate_height=0.0,
               hole_radius=6.0, hole_depth=25.0, peg_radius=2.0, units="mm")


def _warp(x: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
    """Smooth monotone map of [0, 1] onto itself: derivative 1 + a1 cos πx + a2 cos 2πx > 0."""
    return x + a1 * np.sin(np.pi * x) / np.pi + a2 * np.sin(TWO_PI * x) / TWO_PI


def _lost_time(t: np.ndarray, starts: np.ndarray, holds: np.ndarray, ramp: float) -> np.ndarray:
    """Time lost to hesitations up to ``t``: the integral of (1 − speed) of the clock.

    Hesitation j slows the clock with a cos² ramp over ``[starts[j], starts[j] + ramp]``,
    stops it for ``holds[j]`` and restarts it with a sin² ramp of the same length, so the
    clock (and the motion) stops and restarts smoothly. Shapes: t (n,), starts/holds (h,).
    """
    x = t[:, None] - starts[None, :]
    y = x - ramp - holds[None, :]
    down = x / 2 - ramp / TWO_PI * np.sin(np.pi * x / ramp)
    up = ramp / 2 + holds + y / 2 + ramp / TWO_PI * np.sin(np.pi * y / ramp)
    lost = np.where(x <= 0, 0.0, np.where(x < ramp, down, np.where(y <= 0, x - ramp / 2, up)))
    lost = np.where(y >= ramp, ramp + holds, lost)
    return lost.sum(axis=1)


def _damped(tp: np.ndarray, zeta: float, omega: float) -> np.ndarray:
    """Under-damped step response from rest: 1 at tp = 0 with zero slope, decaying to 0."""
    wd = omega * math.sqrt(1 - zeta**2)
    tp = np.maximum(tp, 0.0)
    return np.exp(-zeta * omega * tp) * (np.cos(wd * tp) + zeta * omega / wd * np.sin(wd * tp))


def _first_time(t: np.ndarray, u: np.ndarray, level: float) -> float:
    """First sample time at which the progress reaches ``level``."""
    return float(t[min(int(np.searchsorted(u, level, side="left")), len(t) - 1)])


def _hesitation_clock(rng: np.random.Generator, D: np.ndarray, duration: float, rate: float,
                      travel: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample times and the motion clock of a demo whose segments last ``D`` (rescaled here).

    One to three hesitations stop the clock smoothly, the first in the middle of one of the
    ``travel`` segments, where stopping is most visible. Returns the rescaled segment
    durations, their start times on the motion clock, the sample times ``t`` and the motion
    clock ``tau`` at each sample (held during hesitations).
    """
    n_hes = int(rng.integers(1, 4))
    holds = rng.uniform(*HESITATION_RANGE, n_hes)
    ramp = HESITATION_RAMP
    # Hesitations take at most a third of the demo, the motion the rest.
    holds *= min(1.0, (duration / 3 - n_hes * ramp) / holds.sum())
    paused = float(np.sum(holds + ramp))
    # The last sample falls exactly at the end of the motion.
    n = math.ceil(duration * rate)
    D = D * ((n / rate - paused) / D.sum())
    starts = np.concatenate([[0.0], np.cumsum(D)])
    T_active = float(starts[-1])
    s0 = int(rng.choice(travel))
    chosen = [starts[s0] + D[s0] * rng.uniform(0.3, 0.7)]
    for _ in range(200):
        if len(chosen) == n_hes:
            break
        cand = rng.uniform(0.03, 0.97) * T_active
        if min(abs(cand - c) for c in chosen) > 2 * ramp:  # keep the ramps apart
            chosen.append(cand)
    order = np.argsort(chosen)
    tau_h, holds = np.asarray(chosen)[order], holds[: len(chosen)][order]
    # Demo time at which hesitation j starts slowing down (its plateau sits at tau_h[j]).
    hes_start = tau_h - ramp / 2 + np.concatenate([[0.0], np.cumsum(holds + ramp)[:-1]])
    t = np.arange(n + 1) / rate
    tau = np.clip(t - _lost_time(t, hes_start, holds, ramp), 0.0, T_active)
    return D, starts, t, tau


def _one_demo(
    rng: np.random.Generator, duration: float, rate: float, label: str
) -> tuple[Demo, np.ndarray]:
    """Draw one demonstration lasting about ``duration`` s; returns it and its progress."""
    segs = segments()
    S, n_holes = len(segs), len(HOLES)
    U = segment_boundaries()
    kinds = [kind for kind, _ in segs]

    # --- timing: active durations per segment, then hesitations that stop the clock.
    d_nom = np.array([NOMINAL_DURATION[k] for k in kinds])
    # A per-demo trend (the operator speeds up or slows down over the cycle) on top of the
    # independent per-segment factors: it shifts the middle holes far in normalised time.
    mid = 0.5 * (U[:-1] + U[1:])
    trend = np.exp(rng.uniform(-TREND, TREND) * (mid - 0.5))
    D = rng.uniform(*SEGMENT_FACTOR_RANGE, S) * trend * d_nom
    a1, a2 = rng.uniform(-0.35, 0.35, S), rng.uniform(-0.35, 0.35, S)
    travel = [i for i, k in enumerate(kinds) if k == "travel"]
    D, starts, t, tau = _hesitation_clock(rng, D, duration, rate, travel)
    s = np.clip(np.searchsorted(starts, tau, side="right") - 1, 0, S - 1)
    x = np.clip((tau - starts[s]) / D[s], 0.0, 1.0)
    u = U[s] + (U[s + 1] - U[s]) * _warp(x, a1[s], a2[s])
    u = np.maximum.accumulate(np.clip(u, 0.0, 1.0))  # guard against round-off only
    u[-1] = 1.0

    # --- geometry.
    base = rng.uniform(20.0, 45.0)
    heights = np.clip(base + rng.uniform(-3.0, 3.0, n_holes), 18.0, 47.0)
    geo = _Geometry(
        heights=heights,
        end_height=float(heights[0] + rng.uniform(-1.5, 1.5)),
        bottoms=rng.uniform(-17.0, -13.0, n_holes),
        centre=_disk(rng, 1.0, n_holes),
        end_offset=_disk(rng, 1.5, 1)[0],
        arcs=np.array([rng.uniform(0.0, 8.0) if k == "travel" else 0.0 for k in kinds]),
    )
    X = _path(u, geo)
    seg, v = _locate(u, U)

    # Aiming error on arrival above holes 1..3, corrected by a decaying oscillation.
    for k in range(1, n_holes):
        i_tr = segs.index(("travel", k))
        i_lu, i_de = i_tr + 1, i_tr + 2
        err = _disk(rng, 1.0, 1)[0]
        err *= rng.uniform(2.0, 5.0) / max(float(np.linalg.norm(err)), 1e-9)
        t_arr = _first_time(t, u, U[i_lu])
        settle = _first_time(t, u, U[i_de]) - t_arr
        omega = TWO_PI * rng.uniform(1.0, 2.0)
        zeta = _settling_zeta(float(np.linalg.norm(err)), omega, settle, rng.uniform(0.15, 0.35))
        env = np.linalg.norm(err) * math.exp(-zeta * omega * settle) / math.sqrt(1 - zeta**2)
        if env > SETTLED:  # too little time to settle even when well damped: aim better
            err *= SETTLED / env
        aim = np.where(seg == i_tr, _min_jerk(v), np.where(seg > i_tr, 1.0, 0.0))
        wobble = aim * _damped(t - t_arr, zeta, omega)
        X[:, [0, 2]] += wobble[:, None] * err[None, :]

    # Slow x/z drift over the cycle, present only mid-travel (corrected near the holes).
    phase = t / t[-1]
    weight = np.where(np.isin(seg, travel), _bump(v), 0.0)
    for col in (0, 2):
        amp = rng.uniform(0.8, 2.0, 2)
        ph = rng.uniform(0, TWO_PI, 2)
        drift = amp[0] * np.sin(TWO_PI * phase + ph[0])
        drift += amp[1] * np.sin(4 * np.pi * phase + ph[1])
        X[:, col] += weight * drift
    X += rng.normal(0.0, NOISE_STD, X.shape)
    return Demo(t=t, X=X, names=NAMES, source=label), u


def _disk(rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
    """``n`` points uniform in a disk of ``radius``, shape (n, 2)."""
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, TWO_PI, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def _settling_zeta(amp: float, omega: float, settle: float, zeta0: float) -> float:
    """Smallest damping ratio in [zeta0, 0.85] whose envelope is ≤ SETTLED after ``settle`` s."""
    for zeta in np.linspace(zeta0, 0.85, 80):
        if amp * math.exp(-zeta * omega * settle) / math.sqrt(1 - zeta**2) <= SETTLED:
            return float(zeta)
    return 0.85


@dataclass(frozen=True, eq=False)
class SynthDataset:
    """Synthetic demonstrations with their ground truth.

    Attributes
    ----------
    demos : list of Demo
        Names ("x", "y", "z"), sources "synth-demo-00", "synth-demo-01", ...
    progress : list of array, each shape (n_samples_i,)
        Per demo, the nominal progress u in [0, 1] at each sample; monotone non-decreasing,
        0 at the first and 1 at the last sample.
    rig : Rig
    nominal : array, shape (m, 4)
        Columns u, x, y, z of the nominal path, dense in u.
    seed : int
    """

    demos: list[Demo]
    progress: list[np.ndarray]
    rig: Rig
    nominal: np.ndarray
    seed: int


def _durations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Per-demo total durations in s, stratified in log space so that demos differ a lot."""
    lo, hi = np.log(DURATION_RANGE[0]), np.log(DURATION_RANGE[1])
    if n == 1:
        return np.exp(rng.uniform(lo, hi, 1))
    pos = (np.arange(n) + 0.5 + rng.uniform(-0.25, 0.25, n)) / n
    return np.exp(lo + (hi - lo) * rng.permutation(pos))


#: Most demos of one synthetic data set: a demo takes about 0.1 s to generate and 0.1 MB
#: of CSV at 100 Hz.
MAX_DEMOS = 1000
#: Highest sampling rate (Hz): a 15 s demo at 10 kHz has 150,000 rows.
MAX_RATE = 10_000.0


def synthesize(n_demos: int = 4, seed: int = 0, rate: float = 100.0) -> SynthDataset:
    """Generate teleoperated demonstrations of the peg-in-hole cycle.

    Parameters
    ----------
    n_demos : int
        Number of demonstrations, at least 1.
    seed : int
        Seed of ``numpy.random.default_rng``; the result is deterministic for a seed.
    rate : float
        Sampling rate in Hz.

    Returns
    -------
    SynthDataset

    Raises
    ------
    TeleprimError
        Naming the argument, if ``n_demos`` is not an integer in [1, :data:`MAX_DEMOS`],
        ``rate`` not a number in [10, :data:`MAX_RATE`] Hz, or ``seed`` not an integer in
        ``[0, 2**32)``.
    """
    from teleprim import schema as S

    n_demos = int(S.argument("n_demos", n_demos, S.Number(1, MAX_DEMOS, integer=True)))
    rate = float(S.argument("rate", rate, S.Number(10, MAX_RATE)))
    seed = int(S.argument("seed", seed, S.SEED))
    rng = np.random.default_rng(seed)
    rig = synth_rig()
    durations = _durations(rng, int(n_demos))
    demos, progress = [], []
    for i, duration in enumerate(durations):
        label = f"synth-demo-{i:02d}"
        for _ in range(_MAX_ATTEMPTS):
            demo, u = _one_demo(rng, float(duration), float(rate), label)
            report = evaluate_path(rig, demo.names, demo.X, demo.t)
            if report.success:
                break
        else:  # by construction this does not happen; if it does, the generator is broken
            raise RuntimeError(f"{label}: no clean demonstration in {_MAX_ATTEMPTS} attempts")
        demos.append(demo)
        progress.append(u)
    return SynthDataset(demos=demos, progress=progress, rig=rig, nominal=nominal_path(),
                        seed=int(seed))


def time_normalised_mean(demos: Sequence[Demo], n: int = 1000) -> np.ndarray:
    """Average of the demos after re-sampling each to ``n`` samples over its own duration.

    This is the naive synchronisation the paper argues against: it ignores the demos'
    different timing.

    Returns
    -------
    array, shape (n, n_dofs)
    """
    return np.mean([resample(d, n)[1] for d in demos], axis=0)


_DATASET_FILE = re.compile(r"demo_\d+\.csv|rig\.json|truth/(progress_\d+\.csv|nominal\.csv|README\.txt)")
_NUMBERED = re.compile(r"(demo|truth/progress)_\d+\.csv")


def dataset_files(outdir: str | os.PathLike[str]) -> list[Path]:
    """The files of a dataset already in ``outdir`` (``demo_NN.csv``, ``rig.json``, ``truth/``)."""
    outdir = Path(outdir)
    found = []
    for folder in (outdir, outdir / "truth"):
        if not folder.is_dir():
            continue
        for p in sorted(folder.iterdir()):
            if _DATASET_FILE.fullmatch(p.relative_to(outdir).as_posix()):
                found.append(p)
    return found


def check_dataset_folder(outdir: str | os.PathLike[str], overwrite: bool = False) -> list[Path]:
    """Check that a dataset may be written to ``outdir``; return the files it would replace.

    Raises
    ------
    TeleprimError
        If ``outdir`` is not a folder, or already holds a dataset and ``overwrite`` is false.
    """
    outdir = check_folder(outdir)
    existing = dataset_files(outdir)
    if existing and not overwrite:
        raise TeleprimError(f"{outdir}: already holds a dataset ({len(existing)} files, e.g. "
                            f"{existing[0].relative_to(outdir).as_posix()}); give --overwrite to replace it")
    return existing


def write_dataset(dataset: SynthDataset, outdir: str | os.PathLike[str], overwrite: bool = False) -> list[Path]:
    """Write the demos, the rig and the ground truth under ``outdir`` (created if needed).

    Files: ``demo_NN.csv`` (t, x, y, z), ``rig.json``, ``truth/progress_NN.csv``
    (t, progress), ``truth/nominal.csv`` (u, x, y, z) and ``truth/README.txt``. They are
    written all-or-nothing (:func:`teleprim.io.staged_folder`); other files in ``outdir``
    are left alone.

    Parameters
    ----------
    overwrite : bool
        Replace a dataset already in ``outdir``; its numbered files beyond the new dataset's
        (``demo_NN.csv``, ``truth/progress_NN.csv``) are removed, so the folder holds one
        dataset. Without it, such a folder is refused.

    Returns
    -------
    list of Path
        The demo CSV files, in order.

    Raises
    ------
    TeleprimError
        If ``outdir`` is refused (:func:`check_dataset_folder`) or cannot be written.
    """
    outdir = Path(outdir)
    existing = check_dataset_folder(outdir, overwrite)
    n = len(dataset.demos)
    names = {f"demo_{i:02d}.csv" for i in range(n)} | {f"truth/progress_{i:02d}.csv" for i in range(n)}
    stale = [p for p in existing if _NUMBERED.fullmatch(p.relative_to(outdir).as_posix())
             and p.relative_to(outdir).as_posix() not in names]
    with staged_folder(outdir, remove=stale) as stage:
        truth = stage / "truth"
        for i, (demo, u) in enumerate(zip(dataset.demos, dataset.progress)):
            write_csv(stage / f"demo_{i:02d}.csv", ("t", *demo.names), [demo.t, *demo.X.T])
            write_csv(truth / f"progress_{i:02d}.csv", ("t", "progress"), [demo.t, u])
        dataset.rig.save(stage / "rig.json")
        write_csv(truth / "nominal.csv", ("u", "x", "y", "z"), list(dataset.nominal.T))
        write_text(truth / "README.txt", _README)
    return [outdir / f"demo_{i:02d}.csv" for i in range(n)]


def truth_files(path: str | os.PathLike[str]) -> list[Path]:
    """The files :func:`load_truth` would read from ``path`` (for output checks; no reading)."""
    path = Path(path)
    truth = path / "truth" if (path / "truth").is_dir() else path
    if not truth.is_dir():
        return []
    return sorted(p for p in truth.iterdir() if re.fullmatch(r"progress_\d+\.csv|nominal\.csv", p.name))


@dataclass(eq=False)
class Truth:
    """Ground truth read back by :func:`load_truth`.

    Attributes
    ----------
    progress : list of array, each shape (n_samples_i,)
        Nominal progress per sample of each demo.
    times : list of array, each shape (n_samples_i,)
        The matching sample times.
    nominal : array, shape (m, 4)
        Columns u, x, y, z of the nominal path.
    """

    progress: list[np.ndarray]
    times: list[np.ndarray]
    nominal: np.ndarray


def _read_table(path: Path, header: tuple[str, ...]) -> np.ndarray:
    """Read a checked numeric CSV with exactly ``header``; shape (n_rows, len(header))."""

    def check_header(found: list[str]) -> None:
        if tuple(found) != header:
            raise TeleprimError(f"{path}: header must be {','.join(header)}, found {','.join(found)}")

    def check_rows(first: np.ndarray, rest: np.ndarray, before: float | None):
        bad = ~np.isfinite(first) | ~np.isfinite(rest).all(axis=1)
        return (int(np.argmax(bad)), "non-finite value (NaN or inf)") if bad.any() else None

    return read_table(path, "truth", check_header, check_rows).as_array()


def load_truth(path: str | os.PathLike[str]) -> Truth:
    """Read the ground truth written by :func:`write_dataset`.

    Parameters
    ----------
    path : path-like
        The dataset folder (holding ``truth/``) or the ``truth`` folder itself.

    Raises
    ------
    TeleprimError
        If files are missing or malformed.
    """
    path = Path(path)
    truth = path / "truth" if (path / "truth").is_dir() else path
    if not truth.is_dir():
        raise TeleprimError(f"{path}: no such directory")
    found = {}
    try:
        names = [entry.name for entry in os.scandir(truth)]
    except OSError as exc:
        raise TeleprimError(f"{truth}: cannot read ({exc.strerror or exc})") from None
    for name in names:
        m = re.fullmatch(r"progress_(\d{1,9})\.csv", name)
        if m:
            found[int(m.group(1))] = truth / name
    if not found:
        raise TeleprimError(f"{truth}: no progress_NN.csv files (not a synthetic dataset?)")
    if sorted(found) != list(range(len(found))):
        raise TeleprimError(f"{truth}: progress files are not numbered 00 to {len(found) - 1:02d}")
    if len(found) > MAX_TRUTH_FILES:
        raise TeleprimError(f"{truth}: {len(found)} progress files, more than {MAX_TRUTH_FILES}")
    times, progress = [], []
    for i in range(len(found)):
        data = _read_table(found[i], ("t", "progress"))
        if np.any(np.diff(data[:, 0]) <= 0):
            raise TeleprimError(f"{found[i]}: time is not strictly increasing")
        if np.any(np.diff(data[:, 1]) < 0) or data[0, 1] < 0 or data[-1, 1] > 1:
            raise TeleprimError(f"{found[i]}: progress must be non-decreasing within [0, 1]")
        times.append(data[:, 0])
        progress.append(data[:, 1])
    nominal = _read_table(truth / "nominal.csv", ("u", "x", "y", "z"))
    return Truth(progress=progress, times=times, nominal=nominal)

"""Test data and helpers shared by several test files.

Imported as ``from helpers import ...``: pytest puts ``tests/`` on ``sys.path`` (its default
``prepend`` import mode, the folder has no ``__init__.py``). Fixtures stay in ``conftest.py``,
which is never imported by name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

import teleprim
from teleprim.sharing.roles import SlaveEvents
from teleprim.task.rig import evaluate_path


def reaching_demos(n_demos: int = 3, seed: int = 1, offsets: bool = False) -> list[teleprim.Demo]:
    """Point-to-point movements from about (0, 0) to about (10, 5) in DOFs ``a, b``.

    Each demo has its own duration, time warp and sampling rate; with ``offsets`` their
    clocks also start at different times (0, 5 and 0.25 s), as separate recordings would.
    """
    rng = np.random.default_rng(seed)
    demos = []
    for i, (T, rate, t0) in enumerate([(2.0, 100, 0.0), (2.6, 100, 5.0), (3.1, 50, 0.25)][:n_demos]):
        t0 = t0 if offsets else 0.0
        t = t0 + np.arange(int(T * rate) + 1) / rate
        v = (t - t0) / T
        w = v + 0.15 * (i - 1) * np.sin(np.pi * v) / np.pi  # a demo-specific time warp
        mj = w**3 * (10 - 15 * w + 6 * w**2)
        start = rng.normal(0.0, 0.2, 2)
        goal = np.array([10.0, 5.0]) + rng.normal(0.0, 0.2, 2)
        X = start + (goal - start) * mj[:, None]
        X[:, 1] += 2.0 * np.sin(np.pi * w) ** 2
        X += rng.normal(0.0, 0.005, X.shape)
        demos.append(teleprim.Demo(t=t, X=X, names=("a", "b"), source=f"reach-{i}"))
    return demos


def set_key(value: Any, *keys: str | int) -> Callable[[dict], None]:
    """A mutation of a JSON document: ``set_key(v, "dmp", "alpha_x")(d)`` sets ``d["dmp"]["alpha_x"] = v``."""

    def go(d: dict) -> None:
        node = d
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return go


def hole_bottoms(grid: np.ndarray, y: np.ndarray, gap: float, n: int = 4, below: float = -5.0) -> list[int]:
    """The ``n`` insertions of a mean path: the deepest local minima of ``y`` (array, shape
    (m,)) under ``below``, at least ``gap`` apart on ``grid`` (shape (m,)); sorted indices."""
    minima = [i for i in range(1, grid.size - 1) if y[i] <= y[i - 1] and y[i] < y[i + 1] and y[i] < below]
    picked: list[int] = []
    for i in sorted(minima, key=lambda i: y[i]):
        if all(abs(grid[i] - grid[j]) > gap for j in picked):
            picked.append(i)
    assert len(picked) == n
    return sorted(picked)


def hole_crossing(y: np.ndarray, i: int, level: float) -> tuple[float, int, int]:
    """The height ``level`` (0: the bottom, 1: the lower rim) of the hole whose bottom is sample
    ``i`` of the mean path's ``y`` (array, shape (n,)), and the samples ``lo <= i <= hi`` where
    the descent and the withdrawal cross it: ``(h, lo, hi)``."""
    top = min(y[max(i - 400, 0):i].max(), y[i:i + 400].max())
    h = y[i] + level * (top - y[i])
    lo, hi = i, i
    while lo > 0 and y[lo] < h:
        lo -= 1
    while hi < y.size - 1 and y[hi] < h:
        hi += 1
    return float(h), lo, hi


class KinematicSlave:
    """An ideal slave: the position integrates the commanded velocity (clipped to the
    limit), no contact; its events are the rig's kinematic check of the path."""

    def __init__(self, rig, names, start, dt, velocity_limit):
        self.rig, self.names, self.dt, self.limit = rig, tuple(names), float(dt), float(velocity_limit)
        self._x = np.array(start, dtype=float)
        self.path = [self._x.copy()]

    @property
    def position(self) -> np.ndarray:
        return self._x.copy()

    @property
    def contact_force(self) -> float:
        return 0.0

    def step(self, velocity, dt=None) -> None:
        v = np.clip(np.asarray(velocity, dtype=float), -self.limit, self.limit)
        self._x = self._x + v * (self.dt if dt is None else dt)
        self.path.append(self._x.copy())

    @property
    def events(self) -> SlaveEvents:
        r = evaluate_path(self.rig, self.names, np.array(self.path))
        return SlaveEvents(holes_inserted=r.holes_inserted, missed_holes=r.missed_holes, collisions=r.collisions,
                           contact_steps=r.collision_samples, max_contact_force=0.0, insert_times=r.insert_times)


def start_tie_rule(tied: np.ndarray, wrap: float) -> float:
    """The rhythmic start rule's choice among tied progress values, written out
    (:func:`teleprim.sharing.clock.start_clock`): the earliest tie, unless one in the cycle's
    last ``wrap`` is nearer the start than it (going back), then the one nearest the wrap."""
    last = float(np.max(tied))
    if 1.0 - last <= wrap and 1.0 - last < float(np.min(tied)):
        return last
    return float(np.min(tied))


def floored_belief(belief: np.ndarray, grid: np.ndarray, circular: bool, u: float, lo: float) -> np.ndarray:
    """``compiled_filter.floor_belief`` in numpy: the belief at progress >= ``lo`` (each bin read
    as its copy nearest ``u`` on a circular grid), normalised; nothing kept: unchanged."""
    q = u + (np.mod(grid - u + 0.5, 1.0) - 0.5) if circular else grid
    keep = q >= lo
    kept = belief[keep].sum()
    if not kept > 0:
        return belief
    return np.where(keep[:, None], belief / kept, 0.0)

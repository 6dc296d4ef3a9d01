"""Estimated phases of the training demos, per sample of their own files."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from teleprim.data.demos import Demo

if TYPE_CHECKING:
    from teleprim.learning.model import Primitive


def demo_progress(model: Primitive, j: int, t: np.ndarray | None = None) -> np.ndarray:
    """Estimated progress (fraction of the reference's clock) of demo ``j`` at times ``t``.

    ``t`` defaults to the re-sampled times the EM worked on; other times are interpolated.

    Returns
    -------
    array, shape (n,) like ``t`` (or the re-sampled times)
    """
    tr = model.training
    u = np.asarray(tr.recorded("progress")[j], dtype=float)
    tj = np.asarray(tr.recorded("times")[j], dtype=float)
    return u if t is None else np.interp(t, tj, u)


def model_progress(model: Primitive, u: np.ndarray) -> np.ndarray:
    """Progress on the model's clock of progress ``u`` on the reference's.

    The same unless the demos were re-timed onto a common clock (``training.clock``,
    :func:`teleprim.learning.features.common_clock`), which then maps one onto the other.
    """
    clock = model.training.clock
    if clock is None:
        return np.asarray(u, dtype=float)
    return np.interp(u, np.linspace(0.0, 1.0, len(clock)), np.asarray(clock, dtype=float))


def phases_table(model: Primitive, demos: Sequence[Demo]) -> tuple[list[str], list[np.ndarray]]:
    """Columns ``demo,t,phase,reference`` for every sample of every training demo.

    ``phase`` is in radians in ``[0, 2π)`` (rhythmic) or in ``(0, 1]`` (discrete).
    """
    ref = int(model.training.recorded("reference"))
    cols: list[list[np.ndarray]] = [[], [], [], []]
    for j, d in enumerate(demos):
        s = model.phase.wrap(model.phase.from_progress(model_progress(model, demo_progress(model, j, d.t))))
        cols[0].append(np.full(d.n_samples, j, dtype=int))
        cols[1].append(d.t)
        cols[2].append(s)
        cols[3].append(np.full(d.n_samples, int(j == ref), dtype=int))
    return ["demo", "t", "phase", "reference"], [np.concatenate(c) for c in cols]

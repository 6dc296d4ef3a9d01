"""Re-timing demos onto the reference's clock (``teleprim.learning.features.retime``).

A demo that follows the reference's path with other timing has other forcing terms in its own
time (velocities scale with the local speed, accelerations with its square). Re-timed by
its true alignment, its forcing terms must be the reference's.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim import learn
from teleprim.data.demos import Demo
from teleprim.errors import TeleprimError
from teleprim.learning.features import prepare, retime

T_REF = 8.0


def shape(u: np.ndarray) -> np.ndarray:
    """A closed 2-D path in mm, as a function of progress u in [0, 1]."""
    return 20.0 * np.column_stack([np.sin(2 * np.pi * u), np.cos(4 * np.pi * u)])


def warped_pair(amplitude: float, duration: float, pause: tuple[float, float] | None):
    """The reference, and a copy with duration ``duration`` whose progress is ``warp(t)``."""
    t_ref = np.arange(0.0, T_REF + 1e-9, 0.01)
    ref = Demo(t=t_ref, X=shape(t_ref / T_REF), names=("a", "b"), source="ref")
    t = np.arange(0.0, duration + 1e-9, 0.01)
    v = t / duration
    if pause is not None:  # progress stands still on [p0, p1] of the copy's time
        p0, p1 = pause
        v = np.where(v < p0, v, np.where(v < p1, p0, p0 + (v - p1) * (1 - p0) / (1 - p1)))
    # Monotone warp with fixed ends: its slope 1 + amplitude * 2 pi cos(...) stays positive.
    w = v + amplitude * np.sin(2 * np.pi * v)

    def progress_at(tt):
        return np.interp(tt, t, w)

    return ref, Demo(t=t, X=shape(w), names=("a", "b"), source="copy"), progress_at


def interior(A: np.ndarray) -> np.ndarray:
    n = len(A)
    return A[n // 10: n - n // 10]


@settings(max_examples=15, deadline=None)
@given(amplitude=st.floats(0.02, 0.12), duration=st.floats(5.0, 14.0),
       pause=st.one_of(st.none(), st.tuples(st.floats(0.2, 0.6), st.floats(0.05, 0.2))))
def test_retime_by_the_true_alignment_recovers_the_reference_forcing(amplitude, duration, pause):
    if pause is not None:
        pause = (pause[0], pause[0] + pause[1])
    ref, copy, progress_at = warped_pair(amplitude, duration, pause)
    tr = prepare([ref, copy], "rhythmic", 600, reference=0)
    p_copy = progress_at(tr.times[1])
    obs = retime(tr, [np.linspace(0, 1, 600), np.maximum.accumulate(p_copy)])
    D = 2
    F_ref, F_copy = interior(obs[0][:, :D]), interior(obs[1][:, :D])
    X_ref, X_copy = interior(obs[0][:, D:]), interior(obs[1][:, D:])
    scale = np.ptp(F_ref, axis=0)
    err = np.max(np.abs(F_copy - F_ref) / scale)
    # What is left is the Savitzky-Golay smoothing in the copy's own time (a faster copy is
    # smoothed over more of its path), not the re-timing: over a grid spanning these ranges
    # the worst cases were 0.69 % of the range and 0.14 mm.
    assert err < 0.015, f"re-timed forcing terms differ by {100 * err:.1f}% of their range"
    assert np.max(np.abs(X_copy - X_ref)) < 0.25  # mm, against a 40 mm wide path
    # In its own time (what the EM aligns on) the copy's forcing terms differ far more.
    own = np.max(np.abs(interior(tr.forcing[1] - tr.forcing[0])) / scale)
    assert own > 5 * err


def test_retime_of_the_reference_by_its_own_clock_changes_nothing_but_smoothing():
    ref, copy, _ = warped_pair(0.05, 10.0, None)
    tr = prepare([ref, copy], "rhythmic", 600, reference=0)
    obs = retime(tr, [np.linspace(0, 1, 600)] * 2)
    np.testing.assert_allclose(interior(obs[0]), interior(tr.observed[0]),
                               atol=0.01 * np.ptp(tr.observed[0], axis=0).max())


def test_retime_refuses_a_clock_that_runs_backwards():
    ref, copy, _ = warped_pair(0.05, 10.0, None)
    tr = prepare([ref, copy], "rhythmic", 100, reference=0)
    back = np.linspace(0, 1, 100)
    back[50] = back[40]
    with pytest.raises(ValueError, match="demo 1: progress must be finite and non-decreasing"):
        retime(tr, [np.linspace(0, 1, 100), back])
    with pytest.raises(ValueError, match="shape"):
        retime(tr, [np.linspace(0, 1, 100), np.linspace(0, 1, 99)])


def test_learn_refuses_retiming_where_it_is_undefined():
    ref, copy, _ = warped_pair(0.05, 10.0, None)
    with pytest.raises(TeleprimError, match="re-timing needs the sequence alignment"):
        learn([ref, copy], alignment="literal", retimed=True, n_samples=100, max_iter=2)
    with pytest.raises(TeleprimError, match="re-timing is a step of the EM"):
        learn([ref, copy], method="dtw-dmp", retimed=True, n_samples=100, max_iter=2)
    assert learn([ref, copy], alignment="literal", n_samples=100, max_iter=2).training.retimed is False
    assert learn([ref, copy], n_samples=100, max_iter=2).training.retimed is True

"""Tests of the alignment scores against the synthetic ground truth (evaluation/metrics.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.data.synth import synthesize
from teleprim.errors import TeleprimError
from teleprim.evaluation.metrics import alignment_error, path_key, true_phase_interval


def test_true_phase_interval_constructed():
    # The reference (7 samples, normalised time k/6) hesitates at progress 0.5 for k = 2..4.
    ref = np.array([0.0, 0.25, 0.5, 0.5, 0.5, 0.75, 1.0])
    other = np.array([0.0, 0.125, 0.5, 0.625, 1.0])
    lo, hi = true_phase_interval(ref, other)
    np.testing.assert_allclose(lo, [0.0, 1 / 12, 2 / 6, 4.5 / 6, 1.0])
    np.testing.assert_allclose(hi, [0.0, 1 / 12, 4 / 6, 4.5 / 6, 1.0])
    # A tolerance widens every interval.
    lo2, hi2 = true_phase_interval(ref, np.array([0.625]), atol=0.125)
    np.testing.assert_allclose([lo2[0], hi2[0]], [2 / 6, 5 / 6])
    # Out of range progress maps to the ends.
    lo3, hi3 = true_phase_interval(np.array([0.2, 0.8]), np.array([0.0, 1.0]))
    np.testing.assert_allclose(lo3, [0, 1]) and np.testing.assert_allclose(hi3, [0, 1])
    with pytest.raises(TeleprimError):
        true_phase_interval(np.array([0.0, 0.5, 0.4]), other)


@settings(max_examples=50, deadline=None)
@given(
    steps=st.lists(
        st.one_of(st.just(0.0), st.floats(1e-3, 1.0)), min_size=2, max_size=40
    ),
    data_=st.data(),
)
def test_true_phase_interval_inverts_the_reference(steps, data_):
    ref = np.concatenate([[0.0], np.cumsum(steps)])
    ref /= ref[-1] if ref[-1] > 0 else 1.0
    p = np.array(data_.draw(st.lists(st.floats(0, 1), min_size=1, max_size=20)))
    p = np.clip(p, ref[0], ref[-1])
    lo, hi = true_phase_interval(ref, p)
    s = np.linspace(0, 1, ref.size)
    assert np.all(lo <= hi + 1e-12)
    if ref[-1] > 0:
        # The reference's progress at both interval ends is p.
        np.testing.assert_allclose(np.interp(lo, s, ref), p, atol=1e-9)
        np.testing.assert_allclose(np.interp(hi, s, ref), p, atol=1e-9)
    # A reference sample maps to an interval holding its own normalised time.
    lo_r, hi_r = true_phase_interval(ref, ref)
    assert np.all((lo_r <= s + 1e-12) & (s <= hi_r + 1e-12))


def test_true_phase_interval_on_synthetic_demos():
    ds = synthesize(2, seed=0)
    ref, other = ds.progress[0], ds.progress[1]
    lo, hi = true_phase_interval(ref, other)
    assert lo.shape == hi.shape == other.shape
    assert np.all(np.diff(lo) >= -1e-12) and np.all(np.diff(hi) >= -1e-12)
    # The naive linear alignment is far from the truth somewhere: the demos are asynchronous.
    naive = np.linspace(0, 1, other.size)
    err = np.maximum(lo - naive, 0) + np.maximum(naive - hi, 0)
    assert err.max() > 0.05


def test_path_key_stands_still_where_the_path_does():
    # u, x, y, z: move 0 -> 1 in x over u in [0, 0.5], hold until 0.8, move to x = 3 by u = 1.
    u = np.array([0.0, 0.5, 0.8, 1.0])
    nominal = np.column_stack([u, [0.0, 1.0, 1.0, 3.0], np.zeros(4), np.zeros(4)])
    key = path_key(np.array([0.0, 0.25, 0.5, 0.6, 0.8, 0.9, 1.0]), nominal)
    np.testing.assert_allclose(key, [0.0, 1 / 6, 1 / 3, 1 / 3, 1 / 3, 2 / 3, 1.0])


def test_alignment_error_is_zero_on_the_truth_and_circular_by_default():
    ds = synthesize(2, seed=0)
    ref, other = ds.progress[0], ds.progress[1]
    lo, hi = true_phase_interval(ref, other)
    np.testing.assert_allclose(alignment_error(ref, other, (lo + hi) / 2), 0.0, atol=1e-12)
    # A constant shift of 0.9 cycles is 0.1 of a cycle late on a rhythmic task, 0.9 otherwise
    # (far from the ends, where clipping to [0, 1] does not interfere).
    mid = (lo > 0.2) & (hi < 0.3)
    shifted = lo[mid] + 0.9
    circ = alignment_error(ref, other[mid], shifted)
    flat = alignment_error(ref, other[mid], shifted, circular=False)
    np.testing.assert_allclose(circ, 0.1, atol=1e-9)  # wraps to 0.1 before the interval
    np.testing.assert_allclose(flat, shifted - hi[mid], atol=1e-9)  # past the interval's end
    assert mid.sum() > 5 and np.all(flat > 0.8)

"""Tests of the hard-case generator: its inconsistencies and its ground truth."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from teleprim.data.synth import (
    HOLES,
    Truth,
    load_truth,
    segment_boundaries,
    segments,
    synthesize,
    write_dataset,
)
from teleprim.data.synth_hard import (
    HEIGHT_RANGE,
    MISS_OFFSET,
    HardDataset,
    synthesize_hard,
)
from teleprim.errors import TeleprimError
from teleprim.evaluation.compare import demo_mean_path
from teleprim.task.rig import evaluate_path

SEEDS = range(4)


@functools.cache
def data(seed: int) -> HardDataset:
    return synthesize_hard(4, seed)


def test_deterministic_for_a_seed():
    a, b = synthesize_hard(3, 5), synthesize_hard(3, 5)
    for da, db, ua, ub in zip(a.demos, b.demos, a.progress, b.progress):
        np.testing.assert_array_equal(da.X, db.X)
        np.testing.assert_array_equal(ua, ub)
    assert a.retries == b.retries


@pytest.mark.parametrize("seed", SEEDS)
def test_progress_is_monotone_from_0_to_1(seed):
    for d, u in zip(data(seed).demos, data(seed).progress):
        assert u.shape == (d.n_samples,)
        assert u[0] == 0.0 and u[-1] == 1.0
        assert np.all(np.diff(u) >= 0)
        np.testing.assert_allclose(np.diff(d.t), 0.01)


@pytest.mark.parametrize("seed", SEEDS)
def test_progress_is_held_while_the_operator_retries(seed):
    ds = data(seed)
    for d, u, retries in zip(ds.demos, ds.progress, ds.retries):
        for r in retries:
            inside = (d.t >= r.t_start) & (d.t <= r.t_end)
            assert inside.sum() >= 3
            # The clock holds at the retry's progress ...
            np.testing.assert_allclose(u[inside], r.progress, atol=1e-12)
            # ... while the peg really moves (a retry is not a hesitation).
            travel = np.linalg.norm(d.X[inside][-1] - d.X[inside][0])
            assert travel > 2.0, (r, travel)
            # and it sits at a segment boundary, where the nominal motion would continue.
            assert np.min(np.abs(segment_boundaries() - r.progress)) < 1e-12


@pytest.mark.parametrize("seed", SEEDS)
def test_missed_attempts_touch_the_plate_beside_the_hole(seed):
    ds = data(seed)
    for d, missed, retries in zip(ds.demos, ds.missed, ds.retries):
        misses = [r for r in retries if r.kind == "miss"]
        assert [r.hole for r in misses] == list(np.flatnonzero(missed))
        for r in misses:
            # Each miss is followed by a lift and a re-centring over the same hole.
            i = retries.index(r)
            assert [(q.kind, q.hole) for q in retries[i:i + 3]] == [
                ("miss", r.hole), ("lift", r.hole), ("recentre", r.hole)]
            end = np.searchsorted(d.t, r.t_end)
            x, y, z = d.X[end]
            assert y < 0.0  # pressed on the plate ...
            off = np.hypot(x - HOLES[r.hole, 0], z - HOLES[r.hole, 1])
            assert ds.rig.clearance < off < MISS_OFFSET[1] + 0.5  # ... beside the hole
        rep = evaluate_path(ds.rig, d.names, d.X, d.t)
        # Every hole inserted in order; the only contacts are the misses.
        assert rep.holes_inserted == (0, 1, 2, 3)
        assert rep.collisions == int(missed.sum())


def test_the_inconsistencies_all_occur():
    """Across a few datasets every kind of inconsistency occurs, and not in every demo alike."""
    kinds, skipped, missed = set(), set(), []
    for seed in SEEDS:
        ds = data(seed)
        kinds |= {r.kind for rs in ds.retries for r in rs}
        skipped |= {k for s in ds.skipped for k, _ in s}
        missed += [m.sum() for m in ds.missed]
    assert kinds == {"miss", "lift", "recentre", "correct", "settle"}
    assert skipped == {"hold", "lineup"}
    assert 0 < np.mean(missed) < len(HOLES)


def test_skipped_dwells_are_short():
    ds = data(1)
    U = segment_boundaries()
    segs = segments()
    for d, u, skipped in zip(ds.demos, ds.progress, ds.skipped):
        for kind, k in skipped:
            i = segs.index((kind, k))
            inside = (u > U[i]) & (u < U[i + 1])
            # A nominal dwell is 0.5-0.9 s; a skipped one a few samples.
            assert d.t[inside].size <= 12


def test_carrying_heights_change_from_hole_to_hole():
    """Per-hole heights span far more than the base generator's few mm per demo."""
    spread_hard = [np.ptp(h) for s in SEEDS for h in data(s).heights]
    assert all(HEIGHT_RANGE[0] <= h.min() and h.max() <= HEIGHT_RANGE[1]
               for s in SEEDS for h in data(s).heights)
    assert np.median(spread_hard) > 12.0
    # The demos' measured heights above the holes (the y at each insertion's start) agree.
    ds = data(2)
    for d, u, h in zip(ds.demos, ds.progress, ds.heights):
        U = segment_boundaries()
        for k in range(1, len(HOLES)):
            i = segments().index(("descend", k))
            j = int(np.searchsorted(u, 0.5 * (U[i - 1] + U[i])))  # mid line-up, after corrections
            assert d.X[j, 1] == pytest.approx(h[k], abs=0.5)


def test_demo_mean_at_true_progress_stays_near_the_nominal_path():
    """Retries drop out of the demos' mean at equal true progress: it follows the intended path."""
    ds = data(3)
    truth = Truth(progress=ds.progress, times=[d.t for d in ds.demos], nominal=ds.nominal)
    mean = demo_mean_path(ds.demos, truth)
    # No demo's retry reaches the mean path: its lowest point beside a hole is the plate top
    # only where a hole is (the mean stays above the plate outside the holes' clearance).
    rep = evaluate_path(ds.rig, ("x", "y", "z"), mean)
    assert rep.collisions == 0 and rep.n_inserted == 4


def test_writes_like_the_base_dataset(tmp_path):
    ds = synthesize_hard(2, 1)
    paths = write_dataset(ds, tmp_path)
    truth = load_truth(tmp_path)
    assert len(paths) == 2
    for u, v in zip(truth.progress, ds.progress):
        np.testing.assert_allclose(u, v, atol=1e-9)


def test_harder_than_the_base_generator():
    """Retries make the demos longer and their x-z paths longer than the base ones."""
    def plane_length(d):
        return np.sum(np.linalg.norm(np.diff(d.X[:, [0, 2]], axis=0), axis=1))

    base = [plane_length(d) for s in SEEDS for d in synthesize(4, s).demos]
    hard = [plane_length(d) for s in SEEDS for d in data(s).demos]
    assert np.median(hard) > np.median(base) + 10.0


@pytest.mark.parametrize("bad", [{"n_demos": 0}, {"n_demos": 2.5}, {"rate": 5.0}, {"rate": True}])
def test_bad_arguments(bad):
    with pytest.raises(TeleprimError):
        synthesize_hard(**{"n_demos": 2, **bad})


@pytest.mark.slow
def test_the_em_is_closer_to_the_demos_mean_than_the_baselines_on_the_hard_case():
    """bench/hardcase.py's finding on one seed: the EM ends nearer the demos' mean and aligns
    better than both DTW baselines (seed 1: 0.59 against 1.12 and 1.15 mm; 1.00 against
    1.55 and 1.59 % of a cycle)."""
    from teleprim.evaluation.compare import compare

    ds = synthesize_hard(4, 1)
    truth = Truth(progress=ds.progress, times=[d.t for d in ds.demos], nominal=ds.nominal)
    c = compare(ds.demos, rig=ds.rig, truth=truth, seed=1)
    em = c["em"].metrics
    for base in ("dtw-gmr", "dtw-dmp"):
        b = c[base].metrics
        assert em["demo_mean_error"] < 0.8 * b["demo_mean_error"]
        assert em["alignment_error_percent"] < b["alignment_error_percent"]
    assert em["holes_inserted"] == 4 and em["collisions"] == 0

"""Tests of the synthetic peg-in-hole demonstrations and their ground truth."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from teleprim.data.demos import load_demo
from teleprim.data.synth import (
    HOLES,
    SynthDataset,
    load_truth,
    segment_boundaries,
    segments,
    synthesize,
    time_normalised_mean,
    write_dataset,
)
from teleprim.errors import TeleprimError
from teleprim.task.rig import Rig, evaluate_path


@functools.cache
def data(seed: int) -> SynthDataset:
    # Shared between tests: generation is deterministic and the dataset is never mutated.
    return synthesize(4, seed)


def test_deterministic_for_a_seed():
    a, b = synthesize(4, 3), synthesize(4, 3)
    for da, db, ua, ub in zip(a.demos, b.demos, a.progress, b.progress):
        np.testing.assert_array_equal(da.X, db.X)
        np.testing.assert_array_equal(da.t, db.t)
        np.testing.assert_array_equal(ua, ub)
    assert a.seed == 3


def test_different_seeds_differ():
    a, b = data(0), data(1)
    assert [d.n_samples for d in a.demos] != [d.n_samples for d in b.demos]
    assert not np.allclose(a.demos[0].X[:100], b.demos[0].X[:100])


def test_shape_of_the_dataset():
    ds = data(0)
    assert len(ds.demos) == len(ds.progress) == 4
    assert [d.source for d in ds.demos] == [f"synth-demo-{i:02d}" for i in range(4)]
    assert isinstance(ds.rig, Rig) and ds.rig.n_holes == 4
    assert ds.rig.clearance == pytest.approx(4.0)
    for d, u in zip(ds.demos, ds.progress):
        assert d.names == ("x", "y", "z")
        assert u.shape == (d.n_samples,)
        np.testing.assert_allclose(np.diff(d.t), 0.01)
    assert ds.nominal.shape[1] == 4 and 1000 <= ds.nominal.shape[0] <= 5000
    u = ds.nominal[:, 0]
    assert u[0] == 0 and u[-1] == 1 and np.all(np.diff(u) > 0)
    # The nominal cycle starts and ends above hole 0 and dips to y = -15 in every hole.
    np.testing.assert_allclose(ds.nominal[0, 1:], [-40, 30, -30])
    np.testing.assert_allclose(ds.nominal[-1, 1:], [-40, 30, -30])
    nominal = evaluate_path(ds.rig, ("x", "y", "z"), ds.nominal[:, 1:])
    assert nominal.holes_inserted == (0, 1, 2, 3) and nominal.collisions == 0


def test_timeline():
    segs = segments()
    assert len(segs) == 19
    assert [k for kind, k in segs if kind == "descend"] == [0, 1, 2, 3]
    U = segment_boundaries()
    assert U[0] == 0 and U[-1] == pytest.approx(1) and np.all(np.diff(U) > 0)


def test_rate_and_sizes():
    ds = synthesize(n_demos=1, seed=5, rate=50.0)
    assert len(ds.demos) == 1
    np.testing.assert_allclose(np.diff(ds.demos[0].t), 0.02)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(TeleprimError, match="n_demos"):
            synthesize(n_demos=bad)
    with pytest.raises(TeleprimError, match="rate"):
        synthesize(rate=0.0)


@pytest.mark.parametrize("seed", range(5))
def test_durations_spread(seed):
    durations = [d.duration for d in data(seed).demos]
    assert max(durations) / min(durations) >= 1.6
    assert 8.0 <= min(durations) and max(durations) <= 23.0


@pytest.mark.parametrize("seed", range(5))
def test_progress_is_monotone_ground_truth(seed):
    for u in data(seed).progress:
        assert np.all(np.diff(u) >= 0)
        assert u[0] == pytest.approx(0, abs=1e-9) and u[-1] == 1.0
        # At least one hesitation: progress constant for 0.25 s or more (hesitations last
        # 0.3–1.5 s; the stop and restart ramps are not counted here).
        still = np.diff(u) == 0
        runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], still, [0]]))))[::2]
        assert runs.size and 25 <= runs.max() <= 160


@pytest.mark.parametrize("seed", range(10))
def test_each_demo_inserts_every_hole_cleanly(seed):
    ds = data(seed)
    for d in ds.demos:
        report = evaluate_path(ds.rig, d.names, d.X, d.t)
        assert report.holes_inserted == (0, 1, 2, 3), d.source
        assert report.collisions == 0, d.source
        assert report.min_clearance_margin > 1.0


@pytest.mark.parametrize("seed", range(5))
def test_rhythmic_start_and_end(seed):
    for d in data(seed).demos:
        assert np.linalg.norm(d.X[0] - d.X[-1]) < 4.0
        np.testing.assert_allclose(d.X[0, [0, 2]], HOLES[0], atol=0.5)
        assert 18 <= d.X[0, 1] <= 48


def test_spatial_variance():
    ds = data(2)
    U = segment_boundaries()
    segs = segments()
    heights = [d.X[0, 1] for d in ds.demos]
    assert max(heights) - min(heights) > 2.0
    arrival, settled = [], []
    for d, u in zip(ds.demos, ds.progress):
        for k in (1, 2, 3):
            i = segs.index(("lineup", k))
            dev = np.linalg.norm(d.X[:, [0, 2]] - HOLES[k], axis=1)
            a, b = np.searchsorted(u, U[i]), np.searchsorted(u, U[i + 1])
            arrival.append(dev[a:b + 1].max())
            settled.append(dev[b])
    # A visible wobble on arrival that has settled before the descent.
    assert max(arrival) > 3.0 and max(arrival) < 6.0
    assert max(settled) < 1.5


@pytest.mark.parametrize("seed", range(5))
def test_time_normalised_mean_fails_the_task(seed):
    ds = data(seed)
    mean = time_normalised_mean(ds.demos, 1000)
    report = evaluate_path(ds.rig, ("x", "y", "z"), mean)
    assert report.missed_holes or report.collisions


def test_write_and_load_round_trip(tmp_path):
    ds = data(1)
    out = tmp_path / "synth"
    paths = write_dataset(ds, out)
    assert [p.name for p in paths] == [f"demo_{i:02d}.csv" for i in range(4)]
    assert (out / "truth" / "README.txt").read_text().count("\n") == 2
    assert Rig.load(out / "rig.json") == ds.rig
    for p, d in zip(paths, ds.demos):
        back = load_demo(p)
        assert back.names == ("x", "y", "z")
        np.testing.assert_allclose(back.X, d.X, atol=1e-6)
        np.testing.assert_allclose(back.t, d.t, atol=1e-9)
    for where in (out, out / "truth"):
        truth = load_truth(where)
        assert len(truth.progress) == 4
        for u, t, ref_u, d in zip(truth.progress, truth.times, ds.progress, ds.demos):
            np.testing.assert_allclose(u, ref_u, atol=1e-9)
            np.testing.assert_allclose(t, d.t, atol=1e-9)
        np.testing.assert_allclose(truth.nominal, ds.nominal, atol=1e-6)
    # Writing again over an existing dataset needs overwrite=True (atomic replace).
    with pytest.raises(TeleprimError, match="already holds a dataset"):
        write_dataset(ds, out)
    write_dataset(ds, out, overwrite=True)


def test_load_truth_errors(tmp_path):
    with pytest.raises(TeleprimError, match="no such directory"):
        load_truth(tmp_path / "missing")
    with pytest.raises(TeleprimError, match="progress"):
        load_truth(tmp_path)
    out = tmp_path / "ds"
    write_dataset(synthesize(2, 0), out)
    truth = out / "truth"
    (truth / "nominal.csv").unlink()
    with pytest.raises(TeleprimError, match="nominal.csv"):
        load_truth(out)
    write_dataset(synthesize(2, 0), out, overwrite=True)
    (truth / "progress_01.csv").write_text("t,u\n0,0\n")
    with pytest.raises(TeleprimError, match="progress_01.csv.*header"):
        load_truth(out)
    (truth / "progress_01.csv").write_text("t,progress\n0,0\n0.01,0.5\n0.02,0.4\n")
    with pytest.raises(TeleprimError, match="non-decreasing"):
        load_truth(out)
    (truth / "progress_01.csv").write_text("t,progress\n0,0\n0.01,abc\n")
    with pytest.raises(TeleprimError, match="not a number"):
        load_truth(out)
    (truth / "progress_01.csv").rename(truth / "progress_05.csv")
    with pytest.raises(TeleprimError, match="numbered"):
        load_truth(out)


def test_write_dataset_refuses_a_file_as_outdir(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(TeleprimError):
        write_dataset(synthesize(1, 0), tmp_path / "f")

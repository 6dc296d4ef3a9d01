"""The DTW baselines: where they must succeed, and where the paper says they struggle."""

from __future__ import annotations

import numpy as np
import pytest

from teleprim import learn, load_model
from teleprim.data.demos import Demo
from teleprim.learning.baselines import dtw_align, dtw_progress


def _path(u: np.ndarray) -> np.ndarray:
    a = 2 * np.pi * u
    return np.column_stack([20 * np.sin(a), 10 * np.sin(2 * a), 5 * np.cos(a)])


def _warped_copies(amps=(0.0, 0.3, -0.3, 0.25), durations=(10.0, 14.0, 8.0, 12.0), seed=0):
    """One cycle of a closed 3-D curve, replayed under smooth monotone time warps."""
    rng = np.random.default_rng(seed)
    demos, warps = [], []
    for i, (T, amp) in enumerate(zip(durations, amps)):
        t = np.arange(0.0, T, 0.01)
        u = t / t[-1]
        w = u + amp * np.sin(2 * np.pi * u) / (2 * np.pi)
        assert np.all(np.diff(w) > 0)
        X = _path(w) + rng.normal(0, 0.02, (t.size, 3))
        demos.append(Demo(t, X, ("x", "y", "z"), f"warp-{i}"))
        warps.append(w)
    return demos, warps


def _progress_error(model, demos, warps):
    return [np.mean(np.abs(np.interp(demos[j].t, model.training.times[j], model.training.progress[j])
                           - warps[j])) for j in range(1, len(demos))]


def test_dtw_recovers_a_time_shift_and_stretch_exactly():
    """A demo that is the reference shifted and stretched in time is aligned back onto it."""
    u = np.linspace(0, 1, 500)
    ref = _path(u)
    # The other demo waits 60 samples (a shift), then runs the cycle at a steady pace.
    lag = 60
    w = np.concatenate([np.zeros(lag), np.linspace(0, 1, 500 - lag)])
    other = _path(w)
    est = dtw_progress(ref, other)
    assert np.all(np.diff(est) >= 0)
    assert np.max(np.abs(est[lag:] - w[lag:])) < 2.5 / 499  # within the grid's resolution
    # The waiting samples all map to the start.
    assert np.max(est[:lag]) < 2.5 / 499


def test_dtw_align_recovers_smooth_warps():
    demos, warps = _warped_copies()
    feats = [np.column_stack([np.interp(np.linspace(d.t[0], d.t[-1], 800), d.t, d.X[:, k]) for k in range(3)])
             for d in demos]
    est = dtw_align(feats, reference=0)
    for j in range(1, 4):
        truth = np.interp(np.linspace(0, 1, 800), np.linspace(0, 1, demos[j].n_samples), warps[j])
        assert np.mean(np.abs(est[j] - truth)) < 0.002


@pytest.mark.parametrize("method", ["dtw-gmr", "dtw-dmp"])
def test_baseline_reproduces_warped_copies(method):
    demos, warps = _warped_copies()
    model = learn(demos, kind="rhythmic", method=method, components=20, reference=0, n_samples=400)
    assert model.method == method and model.training.aligned_on.startswith("DTW")
    # Alignment close to the true warps.
    assert np.mean(_progress_error(model, demos, warps)) < 0.006
    # One cycle traces the demonstrated curve: every reproduced point is near the true path.
    X = model.reproduce(start_phase=0.0).X
    dense = _path(np.linspace(0, 1, 4000))
    dist = np.min(np.linalg.norm(X[:, None, :] - dense[None, ::4, :], axis=2), axis=1)
    assert np.percentile(dist, 95) < 1.5  # mm, on a curve 40 mm across


def test_dtw_on_forcing_terms_aligns_worse_than_on_positions():
    """Sec. 2.4: forcing terms of demos at different local speeds differ, and DTW on them
    (DMP + DTW + GMM, Alizadeh 2014) aligns worse than DTW on positions."""
    demos, warps = _warped_copies()
    kw = {"kind": "rhythmic", "components": 20, "reference": 0, "n_samples": 400, "alpha_x": 25.0}
    on_forcing = np.mean(_progress_error(learn(demos, method="dtw-dmp", **kw), demos, warps))
    on_positions = np.mean(_progress_error(learn(demos, method="dtw-gmr", **kw), demos, warps))
    assert on_forcing > 3 * on_positions


def test_dtw_gmr_ignores_the_current_position():
    """Sec. 2.4: GMR from the phase alone does not consider where the end-effector is."""
    demos, _ = _warped_copies()
    offset = np.array([0.0, 6.0, 0.0])
    gmr = learn(demos, kind="rhythmic", method="dtw-gmr", components=20, reference=0, n_samples=400)
    em = learn(demos, kind="rhythmic", method="em", components=20, reference=0, n_samples=400)
    start = demos[0].X[0] + offset
    X_gmr = gmr.reproduce(start=start, start_phase=0.0).X
    X_em = em.reproduce(start=start, start_phase=0.0).X
    assert np.linalg.norm(X_gmr[0] - start) > 5.0  # jumps to the mean path
    assert np.linalg.norm(X_em[0] - start) < 1e-9  # the DMP starts where the robot is
    # ... and moves from there continuously.
    assert np.max(np.linalg.norm(np.diff(X_em[:20], axis=0), axis=1)) < 1.0


@pytest.mark.parametrize("method", ["dtw-gmr", "dtw-dmp"])
def test_baseline_model_file_round_trip(method, tmp_path):
    demos, _ = _warped_copies()
    model = learn(demos, kind="rhythmic", method=method, components=10, n_samples=200)
    path = tmp_path / "m.json"
    model.save(path)
    loaded = load_model(path)
    assert loaded.method == method
    assert loaded.gmm.n_dims == 4  # three DOFs of one kind, plus the phase
    a, b = model.reproduce(), loaded.reproduce()
    np.testing.assert_allclose(a.X, b.X, atol=1e-12)


@pytest.mark.parametrize("method", ["em", "dtw-gmr", "dtw-dmp"])
def test_single_dof_demos(method):
    """One DOF goes through dtaidistance's 1-D routine; the n-D one refuses a single column."""
    demos = []
    for T in (5.0, 7.0, 6.0):
        t = np.arange(0.0, T, 0.01)
        demos.append(Demo(t, 10 * np.sin(2 * np.pi * t / t[-1])[:, None], ("x",), f"T{T}"))
    model = learn(demos, kind="rhythmic", method=method, components=8, n_samples=200)
    X = model.reproduce(start_phase=0.0).X
    assert X.shape[1] == 1 and np.all(np.isfinite(X))
    assert np.ptp(X) == pytest.approx(20.0, rel=0.1)  # the demonstrated amplitude

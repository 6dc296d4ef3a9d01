"""The phase step against a refitted model (``async_em.realign``), after the asynchronous EM."""

from __future__ import annotations

import numpy as np

from teleprim.dmp.phase import make_phase
from teleprim.learning.async_em import realign
from teleprim.learning.baselines import phase_tiled_gmm


def _corner(u: np.ndarray) -> np.ndarray:
    """An L with a sharp corner at u = 0.5 (down, then right), unit sides."""
    return np.column_stack([np.clip(2 * u - 1, 0, None), np.clip(1 - 2 * u, 0, None)])


def _demos(n=300, seed=0):
    """The L under smooth monotone warps; the reference (demo 0) is not warped."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0.0, 1.0, n)
    warps = [u] + [u + a * np.sin(2 * np.pi * u) / (2 * np.pi) for a in (0.4, -0.4, 0.3)]
    assert all(np.all(np.diff(w) > 0) for w in warps)
    obs = [_corner(w) + rng.normal(0, 0.003, (n, 2)) for w in warps]
    return obs, warps


def _reg(obs, phase):
    Z = np.vstack(obs)
    var_s = np.var(phase.from_progress(np.linspace(0, 1, obs[0].shape[0])))
    return 1e-4 * np.append(np.var(Z, axis=0), 1e-2 * var_s)


def test_realign_recovers_the_warps_from_a_wrong_start():
    obs, warps = _demos()
    phase = make_phase("discrete", 4.0)
    reg = _reg(obs, phase)
    u = np.linspace(0.0, 1.0, obs[0].shape[0])
    # Start: the demos read as not warped at all (every phase evenly spaced).
    start = [u.copy() for _ in obs]

    def model(data, progress):
        return phase_tiled_gmm(data, progress, phase, 20, reg)

    before = [np.mean(np.abs(p - w)) for p, w in zip(start[1:], warps[1:])]
    progress, passes = realign(obs, start, 0, phase, model, 10)
    after = [np.mean(np.abs(p - w)) for p, w in zip(progress[1:], warps[1:])]
    assert min(before) > 0.025
    # Within 1 % of the movement on average, every demo (the noise is 0.3 % of a side).
    assert max(after) < 0.01, after
    np.testing.assert_array_equal(progress[0], u)  # the reference keeps its clock
    assert all(np.all(np.diff(p) >= 0) and p[0] == 0 and p[-1] == 1 for p in progress)
    assert passes < 10  # it stopped because nothing moved


def test_realign_started_at_the_truth_stays_there():
    obs, warps = _demos(seed=1)
    phase = make_phase("discrete", 4.0)
    reg = _reg(obs, phase)
    progress, passes = realign(obs, warps, 0, phase,
                               lambda d, p: phase_tiled_gmm(d, p, phase, 20, reg), 5)
    assert passes <= 3
    assert max(np.mean(np.abs(p - w)) for p, w in zip(progress, warps)) < 0.005


def _fan(n=300, seed=0, outlier=0.2):
    """Straight strokes into the origin from a fan of starts (as LASA's Line), observed as
    velocity and position; demo 4 starts farthest out (an outlier among the demos) and holds
    still over 15 % of its samples. Demos 1-3 are smoothly warped; demo 0 is the reference."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0.0, 1.0, n)
    hold = np.clip(u, None, 0.3) + np.clip(u - 0.45, 0, None)
    warps = [u] + [u + a * np.sin(2 * np.pi * u) / (2 * np.pi) for a in (0.4, -0.4, 0.3)]
    warps.append(hold / hold[-1])
    obs = []
    for w, angle in zip(warps, (0.0, 0.05, -0.05, 0.1, outlier)):
        X = (1 - w)[:, None] * np.array([np.sin(angle), np.cos(angle)])
        obs.append(np.hstack([np.gradient(X, u, axis=0), X]) + rng.normal(0, 0.003, (n, 4)))
    return obs, warps


def test_a_path_that_stands_still_over_a_moving_stretch_does_not_hold_itself_in_place():
    """The outlier's path starts standing still over 30 % of its samples while it moves. Fitted
    to the samples as they fall, the window at that phase is that stretch (its mean the
    stretch's, its variance the stretch's extent), so the stretch stays explained where it
    sits; sampled once per phase, it counts once and the path goes back to where it is from
    the truth."""
    obs, warps = _fan()
    phase = make_phase("discrete", 4.0)
    reg = _reg(obs, phase)
    u = np.linspace(0.0, 1.0, obs[0].shape[0])
    stuck = warps[4].copy()
    stuck[(u >= 0.15) & (u < 0.45)] = stuck[np.searchsorted(u, 0.15)]
    start = [w.copy() for w in warps[:4]] + [np.maximum.accumulate(stuck)]
    assert np.max(np.abs(start[4] - warps[4])) > 0.15

    def model(data, progress):
        return phase_tiled_gmm(data, progress, phase, 20, reg)

    def fit(initial, **kw):
        return realign(obs, [p.copy() for p in initial], 0, phase, model, 10, **kw)

    truth, _ = fit(warps)
    progress, passes = fit(start)
    assert np.max(np.abs(progress[4] - truth[4])) < 0.01
    assert np.mean(np.abs(progress[4] - warps[4])) < 0.015
    assert passes < 10
    # The samples as they fall (the former model): the stretch holds itself in place.
    before, before_passes = fit(start, once_per_phase=False, phase_prior=True)
    assert np.max(np.abs(before[4] - truth[4])) > 0.1
    assert before_passes == 10

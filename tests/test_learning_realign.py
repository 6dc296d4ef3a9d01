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

    def model(progress):
        return phase_tiled_gmm(obs, progress, phase, 20, reg)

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
                               lambda p: phase_tiled_gmm(obs, p, phase, 20, reg), 5)
    assert passes <= 3
    assert max(np.mean(np.abs(p - w)) for p, w in zip(progress, warps)) < 0.005

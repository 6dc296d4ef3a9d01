"""The phase-tiled encoding (``learn(encoding="tiled")``, the default for discrete movements).

Its components are weighted moments of all demos over windows of progress; checked against
numpy's weighted mean and covariance, for the property the reproduction needs (GMR of the
positions given the phase follows the demos' per-phase mean), and on a LASA shape where EM's
components specialised on single demos.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.data.lasa import lasa_dataset
from teleprim.dmp.phase import make_phase
from teleprim.errors import TeleprimError
from teleprim.evaluation.lasa import chamfer, dtw_average
from teleprim.learning.baselines import phase_tiled_gmm, tile_weights
from teleprim.learning.features import common_clock
from teleprim.learning.learn import learn
from teleprim.learning.model import Primitive
from teleprim.learning.phases import phases_table


@settings(max_examples=25, deadline=None)
@given(n_demos=st.integers(1, 4), n=st.integers(20, 80), K=st.integers(1, 12), d=st.integers(1, 3),
       width=st.floats(0.2, 2.0), seed=st.integers(0, 2**31))
def test_tiled_components_are_numpys_weighted_moments(n_demos, n, K, d, width, seed):
    rng = np.random.default_rng(seed)
    phase = make_phase("discrete", 2.0)
    data = [rng.normal(size=(n, d)) * rng.uniform(0.1, 10, size=d) + rng.normal(size=d) * 100
            for _ in range(n_demos)]
    progress = [np.sort(rng.uniform(0, 1, n)) for _ in range(n_demos)]
    reg = np.full(d + 1, 1e-6)
    gmm = phase_tiled_gmm(data, progress, phase, K, reg, width)
    Z = np.vstack([np.column_stack([X, phase.from_progress(u)]) for X, u in zip(data, progress)])
    U = np.concatenate(progress)
    c = (np.arange(K) + 0.5) / K
    for k in range(K):
        w = np.exp(-0.5 * ((U - c[k]) / (width / K)) ** 2)
        all_w = np.exp(-0.5 * ((U[:, None] - c[None]) / (width / K)) ** 2)
        ok = all_w.sum(axis=1) > 1e-300  # samples whose weights do not all underflow
        w = w[ok] / all_w[ok].sum(axis=1)
        np.testing.assert_allclose(gmm.means[k], np.average(Z[ok], axis=0, weights=w), rtol=1e-8, atol=1e-8)
        cov = np.atleast_2d(np.cov(Z[ok].T, aweights=w, bias=True)) + np.diag(reg)
        np.testing.assert_allclose(gmm.covariances[k], cov, rtol=1e-6, atol=1e-8)
    assert gmm.priors.sum() == pytest.approx(1.0)


@settings(max_examples=25, deadline=None)
@given(u=st.lists(st.floats(0, 1), min_size=1, max_size=50), K=st.integers(1, 200),
       width=st.floats(0.05, 3.0))
def test_tile_weights_are_a_partition_of_unity(u, K, width):
    W = tile_weights(np.array(u), K, width)
    assert W.shape == (len(u), K) and np.all(np.isfinite(W)) and np.all(W >= 0)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    # The heaviest window is the one whose centre is nearest.
    nearest = np.clip(np.floor(np.array(u) * K), 0, K - 1)
    assert np.all(np.abs(np.argmax(W, axis=1) - nearest) <= 1)


def test_tiled_gmr_follows_the_demos_per_phase_mean():
    # Two groups of demos on either side of a curve, at the same phases: EM may give each
    # group its components; the tiled encoding answers with their mean at every phase.
    phase = make_phase("discrete", 1.0)
    u = np.linspace(0, 1, 400)
    curve = np.column_stack([np.sin(3 * u), np.cos(5 * u)])
    data = [curve + off for off in (0.2, 0.25, -0.2, -0.25)]
    gmm = phase_tiled_gmm(data, [u] * 4, phase, 40, np.full(3, 1e-8))
    X = gmm.predict([2], phase.from_progress(u)[:, None])
    inner = (u > 0.05) & (u < 0.95)  # the windows at the very ends are one-sided
    assert np.max(np.abs(X[inner] - curve[inner])) < 1e-2
    assert np.all(np.diff(gmm.means[:, -1]) < 0), "components ordered along the phase"


def test_tiled_refuses_a_rhythmic_phase():
    with pytest.raises(ValueError, match="discrete"):
        phase_tiled_gmm([np.zeros((10, 1))], [np.linspace(0, 1, 10)], make_phase("rhythmic", 1.0), 2,
                        np.full(2, 1e-6))


def test_learn_encoding_argument():
    demos = lasa_dataset("Line", n_demos=2, seed=0).demos
    with pytest.raises(TeleprimError, match="encoding must be one of"):
        learn(demos, kind="discrete", encoding="kmeans")
    with pytest.raises(TeleprimError, match="rhythmic"):
        learn(demos, kind="rhythmic", encoding="tiled")
    for method in ("em", "dtw-gmr", "dtw-dmp"):
        m = learn(demos, kind="discrete", method=method, n_samples=200, max_iter=3, components=10)
        assert m.training.encoding == "tiled"
        again = Primitive.from_dict(m.to_dict())
        assert again.training.encoding == "tiled"
        np.testing.assert_array_equal(again.gmm.means, m.gmm.means)
    literal = learn(demos, kind="discrete", alignment="literal", n_samples=200, max_iter=3, components=10)
    assert literal.training.encoding == "em"  # no re-timing: the asynchronous EM's GMM


def test_tiled_encoding_brings_the_em_to_the_dtw_average_on_a_c():
    # CShape, seed 0 (a tuning shape): the EM's final refit by EM reproduced it 3.5x the DTW
    # average's Chamfer distance to the demos' mean (1.8x on the common clock); tiled, 0.7x
    # in stop 10, and 1.4x since the tiled encoding's realignment (async_em.realign, which
    # fixed the worst pairs but cost this one; docs/lasa.md): within issue 10's 2x target,
    # and still closer than the EM encoding.
    ds = lasa_dataset("CShape", seed=0)
    mean = ds.mean_shape()
    start = np.mean([d.X[0] for d in ds.demos], axis=0)
    goal = np.mean([d.X[-1] for d in ds.demos], axis=0)
    floor = chamfer(dtw_average(ds.demos), mean)
    scores = {}
    for enc in ("tiled", "em"):
        m = learn(ds.demos, kind="discrete", encoding=enc)
        scores[enc] = chamfer(m.reproduce(start=start, goal=goal).X, mean) / floor
    assert scores["tiled"] <= 2.0 and scores["tiled"] < scores["em"], scores


def _paused(n: int, at: float, length: float) -> np.ndarray:
    """Progress of a demo that pauses for ``length`` of its time at progress ``at``."""
    t = np.linspace(0, 1, n) * (1 + length)
    return np.clip(np.where(t < at, t, np.where(t < at + length, at, t - length)), 0, 1)


@settings(max_examples=20, deadline=None)
@given(at=st.floats(0.1, 0.7), length=st.floats(0.05, 0.3), n_demos=st.integers(3, 7),
       ref=st.integers(0, 6))
def test_common_clock_removes_a_pause_of_the_reference_alone(at, length, n_demos, ref):
    # Every demo moves alike in its own time; the reference alone pauses. On the
    # reference's clock the others stand still while it pauses; on the common clock every
    # demo's progress is its own normalised time again.
    n = 400
    ref = ref % n_demos
    own = np.linspace(0, 1, n)
    p_ref = _paused(n, at, length)  # the reference's true progress at its samples
    u = own
    # Another demo reaches true progress q at normalised time q; on the reference's clock
    # that is the reference's normalised time of first reaching q.
    first = np.array([u[np.searchsorted(p_ref, q, side="left").clip(0, n - 1)] for q in own])
    progress = [u if j == ref else first for j in range(n_demos)]
    clock = common_clock(progress)
    assert clock[0] == 0 and clock[-1] == 1 and np.all(np.diff(clock) >= 0)
    for j, p in enumerate(progress):
        if j == ref:
            continue
        assert np.max(np.abs(p - own)) > 0.4 * length / (1 + length)  # off on the reference's clock
        np.testing.assert_allclose(np.interp(p, u, clock), own, atol=3.0 / n)


def test_phases_table_is_on_the_models_clock():
    demos = lasa_dataset("Line", n_demos=3, seed=1).demos
    m = learn(demos, kind="discrete", n_samples=200, max_iter=3, components=10)
    clock = np.asarray(m.training.clock)
    assert clock.shape == (200,) and clock[0] == 0 and clock[-1] == 1
    _, cols = phases_table(m, demos)
    ref = m.training.reference
    sel = cols[0] == ref
    u = np.interp(cols[1][sel], m.training.times[ref], np.linspace(0, 1, 200))
    np.testing.assert_allclose(cols[2][sel], m.phase.from_progress(np.interp(u, np.linspace(0, 1, 200), clock)))

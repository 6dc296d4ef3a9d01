"""The asynchronous EM on the project's synthetic teleoperated demonstrations.

These are the paper's claims made measurable: the EM aligns demos whose timing differs a
lot (checked against the generator's ground truth), its objective never decreases, and the
learned agent's autonomous reproduction inserts the peg into all holes without touching the
plate elsewhere.
"""

from __future__ import annotations

import numpy as np
import pytest

from teleprim import TeleprimError, learn
from teleprim.data.synth import synthesize, time_normalised_mean
from teleprim.dmp.phase import make_phase
from teleprim.evaluation.metrics import alignment_error
from teleprim.learning.async_em import (
    ALIGNERS,
    Alignment,
    EMOptions,
    EMResult,
    EMStart,
    fit_async_em,
    initial_alignment,
    initial_gmm,
    monotone_path,
)
from teleprim.learning.baselines import phase_tiled_gmm
from teleprim.learning.features import prepare
from teleprim.learning.learn import regularization
from teleprim.learning.learners import LEARNERS, Fit, Learner, Problem, encode
from teleprim.learning.phases import demo_progress
from teleprim.task.rig import evaluate_path

SEEDS = [0, 1, 2, 3, 4]


@pytest.fixture(scope="module")
def learned():
    """One default EM fit per seed (the slow part, shared by the tests below)."""
    out = {}
    for seed in SEEDS:
        ds = synthesize(4, seed)
        out[seed] = (ds, learn(ds.demos, kind="rhythmic"))
    return out


def _alignment_errors(ds, model):
    ref = model.training.reference
    t_ref = np.asarray(model.training.times[ref])
    p_ref = np.interp(t_ref, ds.demos[ref].t, ds.progress[ref])
    errs = {}
    for j, d in enumerate(ds.demos):
        if j != ref:
            errs[j] = alignment_error(p_ref, ds.progress[j], demo_progress(model, j, d.t), ds.nominal)
    return errs


@pytest.mark.parametrize("seed", SEEDS)
def test_alignment_within_two_percent_of_a_cycle(learned, seed):
    ds, model = learned[seed]
    for j, err in _alignment_errors(ds, model).items():
        assert err.mean() < 0.02, f"demo {j}: mean alignment error {100 * err.mean():.2f}% of a cycle"
        # Most samples are much closer than that: the error is not one big offset.
        assert np.median(err) < 0.01


@pytest.mark.parametrize("seed", SEEDS)
def test_objective_never_decreases(learned, seed):
    _, model = learned[seed]
    h = np.asarray(model.training.log_likelihood)
    assert h.size >= 2 and np.all(np.isfinite(h))
    assert np.all(np.diff(h) >= -1e-9 * np.abs(h).max())
    assert h[-1] > h[0]


@pytest.mark.parametrize("seed", SEEDS)
def test_reproduction_inserts_every_hole_without_collision(learned, seed):
    ds, model = learned[seed]
    report = evaluate_path(ds.rig, model.names, model.reproduce().X)
    assert report.n_inserted == 4, report
    assert report.collisions == 0, report


@pytest.mark.parametrize("seed", SEEDS[:2])
def test_estimated_phases_never_run_backwards(learned, seed):
    _, model = learned[seed]
    assert model.training.backward_steps == [0, 0, 0, 0]
    for u in model.training.progress:
        u = np.asarray(u)
        assert np.all(np.diff(u) >= 0) and u[0] >= 0 and u[-1] <= 1


def test_time_normalised_mean_fails_where_the_em_succeeds(learned):
    """The data are hard: averaging the demos over normalised time does not do the task."""
    ds, _ = learned[0]
    mean = time_normalised_mean(ds.demos)
    report = evaluate_path(ds.rig, ds.demos[0].names, mean)
    assert report.n_inserted < 4 or report.collisions > 0


def test_literal_update_stalls_where_the_sequence_update_aligns(learned):
    """The phase update as printed barely leaves its initial guess (documented finding)."""
    ds, seq_model = learned[0]
    lit = learn(ds.demos, kind="rhythmic", alignment="literal", max_iter=15,
                components=seq_model.training.components)
    seq_err = np.mean([e.mean() for e in _alignment_errors(ds, seq_model).values()])
    lit_err = np.mean([e.mean() for e in _alignment_errors(ds, lit).values()])
    assert lit_err > 2 * seq_err
    assert lit.training.alignment == "literal"


def test_monotone_path_matches_brute_force():
    rng = np.random.default_rng(3)
    import itertools

    score = rng.normal(size=(5, 4))
    best, best_path = -np.inf, None
    for path in itertools.combinations_with_replacement(range(4), 5):
        if path[0] != 0 or path[-1] != 3:
            continue
        v = score[np.arange(5), list(path)].sum()
        if v > best:
            best, best_path = v, path
    got = monotone_path(score, anchored=True)
    assert np.isclose(score[np.arange(5), got].sum(), best)
    assert tuple(got) == best_path
    free = monotone_path(score, anchored=False)
    assert np.all(np.diff(free) >= 0)
    assert score[np.arange(5), free].sum() >= best - 1e-12


def test_initial_alignment_recovers_a_known_warp():
    """A demo that is the reference under a monotone time warp is aligned back onto it."""
    u = np.linspace(0, 1, 400)
    warp = u + 0.08 * np.sin(2 * np.pi * u)  # monotone, fixed ends
    f = lambda v: np.column_stack([np.sin(2 * np.pi * v), np.cos(4 * np.pi * v), v])
    ref, other = f(u), f(warp)
    est = initial_alignment([ref, other], reference=0)[1]
    assert np.max(np.abs(est - warp)) < 0.006  # about two grid steps
    # With velocities (as learn() uses), which differ by the warp's slope, a little bias.
    feats = [np.hstack([ref, np.gradient(ref, axis=0)]), np.hstack([other, np.gradient(other, axis=0)])]
    est = initial_alignment(feats, reference=0)[1]
    assert np.mean(np.abs(est - warp)) < 0.01
    assert np.max(np.abs(est - warp)) < 0.02


# --- the registries: a method or a phase update is an object, one line to add ----------------


class _UniformTime(Learner):
    """Test-only learner: the classic time-normalised GMR (every demo's progress evenly
    spaced in its own time), encoded as the DTW baseline on positions encodes."""

    method = "dtw-gmr"

    def fit(self, problem: Problem) -> Fit:
        tr = problem.training
        n = tr.positions.shape[1]
        progress = [np.linspace(0.0, 1.0, n) for _ in tr.times]
        D = len(tr.names)
        reg = np.append(problem.reg[D:2 * D], problem.reg[-1])
        gmm, history, iterations = encode(list(tr.positions), progress, tr.reference, problem.phase,
                                          problem.components, reg, problem.encoding, problem.max_iter,
                                          problem.tol)
        return Fit(gmm, progress, history, iterations, True, [0] * len(progress), "dtw",
                   "uniform time", problem.encoding)


def test_a_registered_learner_is_chosen_by_its_name(monkeypatch):
    ds = synthesize(3, 1)
    monkeypatch.setitem(LEARNERS, "uniform", _UniformTime())
    model = learn(ds.demos, kind="discrete", method="uniform", n_samples=120, components=6)
    # Its GMM is what its fit made: time-normalised positions, tiled (discrete's default).
    training = prepare(ds.demos, "discrete", 120, model.training.reference)
    phase = make_phase("discrete", training.durations[training.reference])
    reg = regularization(training.observed, phase)
    want = phase_tiled_gmm(list(training.positions), [np.linspace(0, 1, 120)] * 3, phase, 6,
                           np.append(reg[3:6], reg[-1]))
    np.testing.assert_array_equal(model.gmm.means, want.means)
    np.testing.assert_array_equal(model.gmm.covariances, want.covariances)
    assert model.method == "dtw-gmr" and model.training.aligned_on == "uniform time"
    for u in model.training.progress:
        np.testing.assert_array_equal(u, np.linspace(0, 1, 120))
    assert np.all(np.isfinite(model.reproduce(dt=0.05).X))  # reproduced as its layout's method
    with pytest.raises(TeleprimError, match="re-timing is a step of the EM; method 'uniform'"):
        learn(ds.demos, method="uniform", retimed=True, n_samples=120, components=6)
    monkeypatch.delitem(LEARNERS, "uniform")
    with pytest.raises(TeleprimError, match=r"method must be one of em, dtw-gmr, dtw-dmp, not 'uniform'"):
        learn(ds.demos, method="uniform")


class _NoPhaseUpdate(Alignment):
    """Test-only phase update: returns the shared initialisation untouched."""

    monotone = True
    warm_start = False

    def __init__(self) -> None:
        self.seen: list[EMOptions] = []

    def fit(self, observed, phase, start: EMStart, options: EMOptions) -> EMResult:
        self.seen.append(options)
        return EMResult(start.gmm, start.progress, [0.0], 0, True, [0] * len(observed))


def test_fit_async_em_runs_the_alignment_named(monkeypatch):
    ds = synthesize(3, 2)
    training = prepare(ds.demos, "rhythmic", 100, 0)
    phase = make_phase("rhythmic", training.durations[0])
    aligner = _NoPhaseUpdate()
    monkeypatch.setitem(ALIGNERS, "none", aligner)
    result = fit_async_em(training.observed, 0, phase, 5, alignment="none", max_iter=7, tol=0.5)
    # The shared initialisation: segments of the reference, evenly spaced missing phases.
    Zref = np.column_stack([training.observed[0], phase.wrap(phase.from_progress(np.linspace(0, 1, 100)))])
    want = initial_gmm(Zref, 5, np.full(Zref.shape[1], 1e-6), circular=True)
    np.testing.assert_array_equal(result.gmm.means, want.means)
    for u in result.progress:
        np.testing.assert_array_equal(u, np.linspace(0, 1, 100))
    assert aligner.seen == [EMOptions(max_iter=7, tol=0.5)]
    with pytest.raises(ValueError, match="alignment must be one of"):
        fit_async_em(training.observed, 0, phase, 5, alignment="nonsense")

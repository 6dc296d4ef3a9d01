"""The start rule with the operator's own deviation (ClockEstimator(start_noise=...)): an
operator resting higher than the demos starts at the cycle's beginning, not on the lift out
of the first hole, and an unambiguous start is where it was."""

from __future__ import annotations

import numpy as np
import pytest

from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import START_WRAP, ClockEstimator, PhaseLikelihood

from helpers import start_tie_rule


def _mean_at(model, u):
    S = np.full((model.n_dofs, 1, 1), float(model.phase.from_progress(np.array([u]))[0]))
    return model.envelope_regressor.predict(S)[..., 0][:, 0]


def test_an_operator_resting_higher_than_the_demos_starts_at_the_beginning(rhythmic):
    """8 mm above the demos' rest and 3 mm off on z: Table 1's likelihood (no noise) is best at
    the lift out of hole 0, where the band is wide, ahead of the operator; it ties with the
    cycle's end (the way back to the start), which the tie rule takes (since stop 20; before,
    "the earliest" took the lift). With the operator's own deviation the rest at the start
    ties too, and wins."""
    x = _mean_at(rhythmic, 0.0) + np.array([0.0, 8.0, -3.0])
    plain = ClockEstimator(rhythmic, [1])
    s = rhythmic.phase.from_progress(rhythmic.phase.progress_samples(plain.start_samples))
    best = s[np.argmax(plain.start_dofs.log_likelihood_pruned(x, s))] / (2 * np.pi)
    assert 0.1 < best < 0.2  # the lift out of the first hole
    table1 = plain.start(x) / (2 * np.pi)
    assert table1 > 1.0 - START_WRAP  # the cycle's end: behind the operator, recoverable
    noisy = ClockEstimator(rhythmic, [1], start_noise=0.2).start(x) / (2 * np.pi)
    assert noisy < 0.02 or noisy > 0.98  # the cycle's beginning (behind it is recoverable)
    default = ClockEstimator(rhythmic, [1], **AgentSynchronized.CLOCK_DEFAULTS).start(x) / (2 * np.pi)
    assert default == pytest.approx(noisy)


def test_the_start_noise_is_the_likelihood_the_rule_maximises(rhythmic):
    """Against the batched reference: the start is the earliest phase within the tolerance of
    the best under the model's position variance plus (start_noise * spread)^2 (or the tie
    nearest the wrap, in the cycle's last START_WRAP, where that is nearer the start)."""
    c = ClockEstimator(rhythmic, [1], start_noise=0.2)
    ref = PhaseLikelihood(rhythmic, range(rhythmic.n_dofs))
    ref = PhaseLikelihood(rhythmic, range(rhythmic.n_dofs), position_noise=0.2 * ref.spread)
    u = rhythmic.phase.progress_samples(c.start_samples)
    s = rhythmic.phase.from_progress(u)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = _mean_at(rhythmic, rng.uniform()) + rng.normal(0.0, 3.0, rhythmic.n_dofs)
        ll = ref.log_likelihood(x, s)
        ties = np.flatnonzero(ll >= ll.max() - c.start_tolerance)
        pick = start_tie_rule(u[ties], START_WRAP)
        assert c.start(x) == pytest.approx(s[ties[u[ties] == pick][0]])


@pytest.mark.parametrize("u", [0.3, 0.5, 0.7])
def test_a_start_on_the_mean_path_is_never_put_ahead(rhythmic, u):
    """On the mean path mid-cycle: Table 1's rule within 0.03 cycle of it; with the noise the
    ties are wider (a still stretch behind ties with the truth) and the earliest of them may be
    behind, by at most a quarter cycle, but never more than 0.02 ahead."""
    x = _mean_at(rhythmic, u)
    table1 = ClockEstimator(rhythmic, [1]).start(x) / (2 * np.pi)
    assert abs(table1 - u) < 0.03
    noisy = ClockEstimator(rhythmic, [1], start_noise=0.2).start(x) / (2 * np.pi)
    assert -0.25 < noisy - u < 0.02


@pytest.mark.parametrize("bad", [-0.1, np.nan, np.inf])
def test_the_start_noise_refuses_bad_values(rhythmic, bad):
    with pytest.raises(ArgumentError, match="start_noise"):
        ClockEstimator(rhythmic, [1], start_noise=bad)

"""The clock of the agent-synchronized mode (sharing/clock.py, Table 1): its start, its hold
outside the demonstrations, its parameters, its slope, and the choice of estimator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleprim.data.demos import Demo
from teleprim.evaluation.demo import retimed
from teleprim.sharing import clock as clock_module
from teleprim.sharing.agents import (
    AgentSynchronized,
)
from teleprim.sharing.clock import ESTIMATORS, ClockEstimator
from teleprim.sharing.phase_filter import PhaseFilter
from teleprim.sharing.roles import Clock

from helpers import start_tie_rule

SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def test_start_clock_is_the_earliest_of_tied_rest_phases(rhythmic, synth1):
    """The peg rests above hole 0 at the start, after its insertion and at the end: start at 0."""
    c = ClockEstimator(rhythmic, [1])
    s = c.start(synth1.demos[4].X[0])
    assert rhythmic.phase.to_progress(np.array([s]))[0] < 0.05


class _TiedLikelihood:
    """A stand-in likelihood: 0 nats at the given progress values' nearest samples, -10 elsewhere."""

    def __init__(self, phase, ties, samples):
        self.u = phase.progress_samples(samples)
        self.ll = np.full(samples, -10.0)
        for v in ties:
            self.ll[int(np.argmin(np.abs(self.u - v)))] = 0.0

    def log_likelihood_pruned(self, position, s):
        return self.ll


@settings(max_examples=60, deadline=None)
@given(ties=st.lists(st.floats(0.0, 0.999), min_size=1, max_size=5))
def test_start_ties_on_a_cycle_count_its_end_as_before_its_start(ties):
    """On a rhythmic clock a tie within the cycle's last START_WRAP counts as that far before
    the start (default 42 of the bench: the operator 20 mm above every demo tied the cycle's
    end, 0.998, with the lift out of hole 0, 0.205, and "earliest" took the lift, 0.2 cycle
    ahead); ties further into the cycle keep the earliest (a mid-cycle operator tied 0.44 with
    0.69: not 0.69); on a discrete clock the earliest, as before."""
    from teleprim.dmp.phase import DiscretePhase, RhythmicPhase

    n = 1300
    ring = RhythmicPhase(duration=10.0)
    lik = _TiedLikelihood(ring, ties, n)
    tied = lik.u[lik.ll == 0.0]
    s0 = clock_module.start_clock(lik, ring, np.zeros(3), n)
    pick = start_tie_rule(tied, clock_module.START_WRAP)
    assert s0 == ring.from_progress(np.array([pick]))[0]  # start_clock's own samples: exact
    line = DiscretePhase(duration=10.0)
    lik = _TiedLikelihood(line, ties, n)
    tied = lik.u[lik.ll == 0.0]
    assert clock_module.start_clock(lik, line, np.zeros(3), n) == line.from_progress(tied)[0]


@pytest.mark.parametrize(("ties", "start"), [([0.205, 0.998], 0.998), ([0.444, 0.696], 0.444),
                                             ([0.008, 0.995], 0.995), ([0.0, 0.999], 0.0), ([0.5, 0.96], 0.96)])
def test_start_ties_examples(ties, start):
    from teleprim.dmp.phase import RhythmicPhase

    ring = RhythmicPhase(duration=10.0)
    lik = _TiedLikelihood(ring, ties, 1300)
    u = ring.to_progress(np.array([clock_module.start_clock(lik, ring, np.zeros(3), 1300)]))[0]
    assert u == pytest.approx(start, abs=1e-3)


def test_an_operator_above_every_demo_starts_at_the_cycles_end_not_at_the_lift():
    """``bench/sharing_quality.py``'s default seed 42 (its failures named the rule): the
    operator's recording starts 20 mm above every demo over hole 0, where the likelihood ties
    the cycle's end (0.999, the way back to the start) with the lift out of hole 0 (0.2). The
    agent-synchronized session starts at the end, and inserts the holes in their order with
    no collision (with the lift it collided at hole 0 and went on a hole ahead)."""
    import teleprim
    from teleprim.data import synth
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    ds = synth.synthesize(5, seed=42, rate=100.0)
    model = teleprim.learn(ds.demos[:4], kind="rhythmic")
    op = retimed(ds.demos[4], model.phase.duration)
    c = ClockEstimator(model, [1], **AgentSynchronized.CLOCK_DEFAULTS)
    u0 = float(model.phase.to_progress(np.array([c.start(op.X[0])]))[0])
    assert u0 > 0.99
    m = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, 1.0), ("y",)).metrics()
    assert m["success"] and m["holes_inserted"] == [0, 1, 2, 3]


def test_clock_holds_when_the_operator_leaves_the_demonstrations(rhythmic):
    c = ClockEstimator(rhythmic, [1])
    c.start(rhythmic.start)
    for _ in range(30):
        c.update(rhythmic.start, 1e-3)
    s = c.s
    far = rhythmic.start + np.array([0.0, 1e4, 0.0])
    for _ in range(100):
        assert c.update(far, 1e-3) == s
    assert c.state.held


@pytest.mark.parametrize("kwargs", [{"window": 0}, {"step": 0.0}, {"increment": -1.0}, {"sigma_s": 0.0},
                                    {"period": 0.0}, {"average": "mean"}, {"lookback": 0}, {"min_gain": -1},
                                    {"position_noise": -0.1}, {"velocity_noise": np.nan}, {"velocity_span": 0.0},
                                    {"fastest": 0.0}, {"pace_window": 0.0}, {"pace_prior": -1.0},
                                    {"skip_slack": -1.0}, {"skip_window": 0.0}])
def test_clock_refuses_bad_parameters(rhythmic, kwargs):
    with pytest.raises(ValueError):
        ClockEstimator(rhythmic, [1], **kwargs)


def _kinematic_run(model, recording: Demo, axes, speed: float, dt: float = 1e-3):
    """Agent-synchronized run on an ideal slave (position = integral of the command)."""
    agent = AgentSynchronized(model, list(axes), velocity_limit=400.0)
    idx = [model.dof_index(a) for a in axes]
    t0 = recording.t - recording.t[0]
    n = int(t0[-1] / speed / dt)
    tt = np.arange(1, n + 1) * dt * speed
    replay = np.column_stack([np.interp(tt, t0, recording.X[:, j]) for j in idx])
    x = recording.X[0].copy()
    agent.reset(x)
    s = np.empty(n)
    for i in range(n):
        v = agent.step(x, dt)
        x = x + v * dt
        x[idx] = replay[i]
        s[i] = agent.s
    # The least-squares slope: the clock's end is where the lead parks it when the recording
    # ends on a still stretch (into the next cycle's first hole, lead_descent), the same
    # 0.065 cycle ahead at every speed, which the end-to-end slope would count as pace.
    return float(np.polyfit(np.arange(n) * dt, s, 1)[0])


def test_clock_slope_follows_the_operators_speed(rhythmic, synth1):
    """Replayed at 0.5x and 2x, the clock runs at about half and twice its 1x slope (the
    slope fitted over the run)."""
    op = retimed(synth1.demos[4], rhythmic.phase.duration)
    slopes = {f: _kinematic_run(rhythmic, op, ("y", "z"), f) for f in (0.5, 1.0, 2.0)}
    assert slopes[1.0] / rhythmic.phase.omega == pytest.approx(1.0, abs=0.1)
    assert slopes[0.5] / slopes[1.0] == pytest.approx(0.5, abs=0.1)
    assert slopes[2.0] / slopes[1.0] == pytest.approx(2.0, abs=0.2)



# --- the estimator: a registry, the window search by default ------------------------------

def test_window_estimator_is_the_default_and_the_filter_a_setting(rhythmic):
    assert ClockEstimator(rhythmic, [1]).filter is None
    assert isinstance(ClockEstimator(rhythmic, [1], estimator="filter").filter, PhaseFilter)
    with pytest.raises(ValueError):
        ClockEstimator(rhythmic, [1], estimator="particles")


def test_an_estimator_is_one_registry_entry(rhythmic, monkeypatch):
    """A name added to ESTIMATORS is accepted, its factory gets the clock and the options,
    and what it returns is the belief the clock follows."""
    seen = {}

    def factory(clock, options):
        seen["clock"], seen["options"] = clock, options
        return clock_module._phase_filter(clock, options)

    monkeypatch.setitem(ESTIMATORS, "mine", factory)
    c = ClockEstimator(rhythmic, [1], estimator="mine", filter_options={"bins": 64})
    assert seen["clock"] is c and seen["options"] == {"bins": 64}
    assert isinstance(c.filter, PhaseFilter) and c.settings()["estimator"] == "mine"


def test_the_estimator_is_a_clock_and_reports_table_1s_settings(rhythmic):
    c = ClockEstimator(rhythmic, [1], window=300, step=1e-3, increment=2e-3, start_samples=500)
    assert isinstance(c, Clock)
    s = c.settings()
    assert (s["N"], s["delta"], s["Delta"], s["N2"]) == (300, 1e-3, 2e-3, 500)
    assert s["sigma_s"] == pytest.approx(300 * 1e-3 / 8) and s["lookback"] == 300 // 4
    assert s["estimator"] == "window"

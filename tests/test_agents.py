"""The agents of Sec. 3 (sharing/agents.py): Eq. 3, limits and NaN-freedom far from the
demonstrations, switching to autonomy, the tracking halt, the clock they run on, their settings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleprim.errors import ArgumentError, TeleprimError
from teleprim.sharing.agents import (
    AgentSynchronized,
    HumanSynchronized,
    merge,
    validate_gamma,
)
from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.roles import Agent

SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# --- Eq. 3 -------------------------------------------------------------------------------

def test_merge_is_eq3_per_axis():
    g = np.array([1.0, 0.0, 0.25])
    vo, va = np.array([1.0, 2.0, 4.0]), np.array([-1.0, 5.0, 8.0])
    np.testing.assert_allclose(merge(g, vo, va), [1.0, 5.0, 0.25 * 4 + 0.75 * 8])


@pytest.mark.parametrize("gamma", [[1.2, 0, 0], [-0.1, 0, 1], [np.nan, 0, 1], [0, 1]])
def test_gamma_outside_unit_interval_or_wrong_length_is_refused(gamma):
    with pytest.raises(ValueError):
        validate_gamma(np.array(gamma, dtype=float), 3)


# --- agents: limits, NaN-freedom, switching ---------------------------------------------------

def _agent(model, kind: str, axes):
    if kind == "agent-sync":
        return AgentSynchronized(model, axes, velocity_limit=50.0, tracking_threshold=None)
    return HumanSynchronized(model, axes, velocity_limit=50.0)


@pytest.mark.parametrize("which,axes", [("rhythmic", ["y"]), ("discrete", ["a"])])
@pytest.mark.parametrize("kind", ["agent-sync", "human-sync"])
@SLOW
@given(seed=st.integers(0, 10_000), scale=st.sampled_from([1.0, 1e3, 1e8]))
def test_steps_far_from_the_demos_are_finite_and_within_limits(which, axes, kind, seed, scale, request):
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(seed)
    agent = _agent(model, kind, axes)
    agent.reset(model.start + rng.normal(0, scale, model.n_dofs))
    op = [model.dof_index(a) for a in axes]
    for _ in range(40):
        v = agent.step(model.start + rng.normal(0, scale, model.n_dofs), float(rng.choice([1e-3, 1e-2])))
        assert np.all(np.isfinite(v))
        assert np.all(np.abs(v) <= 50.0 + 1e-9)
        assert np.all(v[op] == 0.0)
        assert math.isfinite(agent.s)


@pytest.mark.parametrize("which,axes", [("rhythmic", ["y"]), ("discrete", ["a"])])
@SLOW
@given(seed=st.integers(0, 10_000))
def test_switching_autonomy_at_random_moments_is_smooth(which, axes, seed, request):
    """Commands stay finite and within limits; a switch leaves the DMP's state as it is, and the
    agent's velocity is continuous across it.

    The velocity comparison runs the lead at 8 times the learned pace (the default until stop
    29): at the default 16 the lead alone changes the velocity by nearly the movement's mean
    speed in a step (the clock moving 0.02 of the movement per ms), so ordinary steps bound
    nothing. The state check holds at any pace (the second agent)."""
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(seed)
    agent = AgentSynchronized(model, axes, velocity_limit=1e4, tracking_threshold=None, tracking_gain=0.0,
                              lead_pace=8.0)
    default_lead = AgentSynchronized(model, axes, velocity_limit=1e4, tracking_threshold=None, tracking_gain=0.0)
    x = np.array(model.start, dtype=float)
    x2 = x.copy()
    agent.reset(x)
    default_lead.reset(x2)
    op = [model.dof_index(a) for a in axes]
    switch = set(rng.choice(np.arange(20, 400), size=4, replace=False).tolist())
    free = np.setdiff1d(np.arange(model.n_dofs), op)
    prev, jumps, ordinary = None, [], [0.0]
    for i in range(400):
        if i in switch:
            for a in (agent, default_lead):
                state = a.x.copy(), a.v.copy()
                a.set_autonomous(not a.autonomous)
                assert np.array_equal(a.x, state[0]) and np.array_equal(a.v, state[1])
        v2 = default_lead.step(x2, 1e-3)
        assert np.all(np.isfinite(v2)) and np.all(np.abs(v2) <= 1e4)
        x2 = x2 + v2 * 1e-3
        v = agent.step(x, 1e-3)
        assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= 1e4)
        if prev is not None:
            (jumps if i in switch else ordinary).append(float(np.abs(v[free] - prev[free]).max()))
        x = x + v * 1e-3
        prev = v
    # The DMP state is continuous across a switch: its velocity changes no more than in an
    # ordinary step, plus 5% of the movement's mean speed (range of positions / duration).
    pos = model.gmm.means[:, model.layout["position"]] if "position" in model.layout else model.gmm.means
    scale = float(np.ptp(pos, axis=0).max() / model.phase.duration)
    assert max(jumps) <= max(ordinary) + 0.05 * scale


def test_autonomous_clock_advances_at_the_learned_rate(rhythmic):
    agent = AgentSynchronized(rhythmic, ["y"])
    agent.reset(rhythmic.start)
    agent.set_autonomous(True)
    s0 = agent.s
    x = np.array(rhythmic.start, dtype=float)
    for _ in range(500):
        x = x + agent.step(x, 1e-3) * 1e-3
    assert (agent.s - s0) / 0.5 == pytest.approx(rhythmic.phase.omega, rel=1e-9)


def test_clock_halts_while_the_slave_cannot_follow(rhythmic):
    """In autonomy a slave that never moves halts the clock, for ``retry`` s at most (then it
    goes on at the learned pace: tests/test_agent_sync_halt.py)."""
    agent = AgentSynchronized(rhythmic, ["y"], tracking_threshold=1.0, retry=10.0)
    stuck = np.array(rhythmic.start, dtype=float)
    agent.reset(stuck)
    agent.set_autonomous(True)
    for _ in range(2000):
        agent.step(stuck, 1e-3)  # the slave never moves
    s = agent.s
    for _ in range(200):
        agent.step(stuck, 1e-3)
    assert agent.halted and agent.s == s


def test_discrete_clock_decreases(discrete, reaching):
    demo = reaching[0]
    agent = AgentSynchronized(discrete, ["a"])
    x = demo.X[0].copy()
    agent.reset(x)
    s = [agent.s]
    for t in np.arange(0.001, demo.t[-1], 1e-3):
        x = x + agent.step(x, 1e-3) * 1e-3
        x[0] = np.interp(t, demo.t, demo.X[:, 0])
        s.append(agent.s)
    s = np.array(s)
    assert np.all(np.diff(s) <= 1e-12)
    assert s[-1] < 0.2 * s[0]


def test_agent_refuses_bad_inputs(rhythmic):
    with pytest.raises(ValueError):
        AgentSynchronized(rhythmic, [])
    agent = HumanSynchronized(rhythmic, ["y"])
    with pytest.raises(RuntimeError):
        agent.step(rhythmic.start, 1e-3)
    agent.reset(rhythmic.start)
    with pytest.raises(ValueError):
        agent.step(rhythmic.start[:2], 1e-3)
    with pytest.raises(ValueError):
        agent.step(rhythmic.start, 0.0)
    assert np.all(agent.step(np.array([np.nan, 0.0, 0.0]), 1e-3) == 0.0)



# --- the clock an agent runs on, and what a run records of it ----------------------------

class _CountingClock:
    """A Clock that wraps the default estimator and counts what the agent asks of it."""

    def __init__(self, inner):
        self.inner = inner
        self.calls = {"start": 0, "update": 0, "advance_learned": 0, "observe": 0, "autonomous_start": 0}

    @property
    def s(self):
        return self.inner.s

    @s.setter
    def s(self, value):
        self.inner.s = value

    def start(self, position):
        self.calls["start"] += 1
        return self.inner.start(position)

    def update(self, position, dt=None):
        self.calls["update"] += 1
        return self.inner.update(position, dt)

    def advance_learned(self, dt, tau=1.0):
        self.calls["advance_learned"] += 1
        return self.inner.advance_learned(dt, tau)

    def observe(self, position, dt):
        self.calls["observe"] += 1
        return self.inner.observe(position, dt)

    def autonomous_start(self, s):
        self.calls["autonomous_start"] += 1
        return self.inner.autonomous_start(s)

    def settings(self):
        return {"estimator": "counting"}


def test_agent_synchronized_runs_on_the_clock_it_is_given(rhythmic, synth1):
    """A given clock drives the agent exactly as the default one does (same clock, same
    commands), and the agent uses it through the Clock protocol only."""
    dof = [rhythmic.dof_index("y")]
    counting = _CountingClock(ClockEstimator(rhythmic, dof, **AgentSynchronized.CLOCK_DEFAULTS))
    given_clock = AgentSynchronized(rhythmic, ["y"], clock=counting)
    default = AgentSynchronized(rhythmic, ["y"])
    op = synth1.demos[4].X
    for a in (given_clock, default):
        a.reset(op[0])
    for i, x in enumerate(op[:300]):
        if i == 200:
            given_clock.set_autonomous(True)
            default.set_autonomous(True)
        assert np.array_equal(given_clock.step(x, 1e-3), default.step(x, 1e-3))
        assert given_clock.s == default.s
    assert counting.calls["start"] == 1 and counting.calls["update"] > 0 and counting.calls["advance_learned"] > 0
    assert counting.calls["autonomous_start"] == 1
    assert given_clock.settings()["estimator"] == "counting"


def test_a_given_clock_refuses_the_default_clocks_options(rhythmic):
    clock = ClockEstimator(rhythmic, [rhythmic.dof_index("y")])
    with pytest.raises(TeleprimError, match="min_gain"):
        AgentSynchronized(rhythmic, ["y"], clock=clock, min_gain=1.0)


def test_agents_report_their_settings(rhythmic):
    """Each agent reports its own settings (the session records them): the clock's first for
    the agent-synchronized one, the wait for the human-synchronized one."""
    a = AgentSynchronized(rhythmic, ["y"], window=300, retry=0.25)
    assert isinstance(a, Agent)
    s = a.settings()
    assert list(s)[-6:] == ["coupling", "retry", "tracking_gain", "bores", "shared_halt", "autonomous_match"]
    assert s["N"] == 300 and s["retry"] == 0.25 and s["tracking_gain"] == AgentSynchronized.TRACKING_GAIN == 30.0
    assert s["coupling"] is False and s["shared_halt"] is False and "wait_for_operator" not in s
    assert s["autonomous_match"] == 5.0
    assert AgentSynchronized(rhythmic, ["y"], autonomous_match=None).settings()["autonomous_match"] is None
    assert s["bores"] is None  # an agent built without a rig
    assert AgentSynchronized(rhythmic, ["y"], shared_halt=True).settings()["shared_halt"] is True
    h = HumanSynchronized(rhythmic, ["y"], wait_for_operator=None)
    assert h.settings() == {"coupling": True, "retry": 0.5, "tracking_gain": 10.0, "bores": None,
                            "lag_test": "progress", "wait_for_operator": None, "start_noise": 0.2}
    assert AgentSynchronized(rhythmic, ["y"], tracking_gain=12.5).settings()["tracking_gain"] == 12.5
    assert HumanSynchronized(rhythmic, ["y"], tracking_gain=np.int64(20)).settings()["tracking_gain"] == 20.0


@pytest.mark.parametrize("bad", [-1.0, np.nan, np.inf, "10", True, np.bool_(True)])
def test_the_tracking_gain_refuses_what_is_not_a_number_at_least_zero(rhythmic, bad):
    for cls in (AgentSynchronized, HumanSynchronized):
        with pytest.raises(ArgumentError, match="tracking_gain must be a number >= 0"):
            cls(rhythmic, ["y"], tracking_gain=bad)


@pytest.mark.parametrize("bad", [-0.1, np.nan, np.inf])
def test_the_human_synchronized_start_refuses_bad_noise(rhythmic, bad):
    with pytest.raises(ArgumentError, match="start_noise must be >= 0"):
        HumanSynchronized(rhythmic, ["y"], start_noise=bad)

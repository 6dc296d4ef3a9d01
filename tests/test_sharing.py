"""Shared teleoperation: Eq. 3, the clock of Table 1, both agents, and their compiled kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import reaching_demos
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim.data.demos import Demo
from teleprim.data.synth import synthesize
from teleprim.sharing.agents import (
    AgentSynchronized,
    HumanSynchronized,
    merge,
    validate_gamma,
)
from teleprim.sharing.clock import ClockEstimator

SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def synth1():
    return synthesize(5, seed=1)


@pytest.fixture(scope="module")
def rhythmic(synth1):
    return teleprim.learn(synth1.demos[:4], kind="rhythmic")


@pytest.fixture(scope="module")
def discrete():
    return teleprim.learn(reaching_demos(3), kind="discrete")


def retimed(demo: Demo, duration: float) -> Demo:
    t = demo.t - demo.t[0]
    return Demo(t=t * duration / t[-1], X=demo.X, names=demo.names, source="retimed")


# --- Eq. 3 -------------------------------------------------------------------------------

def test_merge_is_eq3_per_axis():
    g = np.array([1.0, 0.0, 0.25])
    vo, va = np.array([1.0, 2.0, 4.0]), np.array([-1.0, 5.0, 8.0])
    np.testing.assert_allclose(merge(g, vo, va), [1.0, 5.0, 0.25 * 4 + 0.75 * 8])


@pytest.mark.parametrize("gamma", [[1.2, 0, 0], [-0.1, 0, 1], [np.nan, 0, 1], [0, 1]])
def test_gamma_outside_unit_interval_or_wrong_length_is_refused(gamma):
    with pytest.raises(ValueError):
        validate_gamma(np.array(gamma, dtype=float), 3)


# --- the clock ------------------------------------------------------------------------------

def test_start_clock_is_the_earliest_of_tied_rest_phases(rhythmic, synth1):
    """The peg rests above hole 0 at the start, after its insertion and at the end: start at 0."""
    c = ClockEstimator(rhythmic, [1])
    s = c.start(synth1.demos[4].X[0])
    assert rhythmic.phase.to_progress(np.array([s]))[0] < 0.05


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
    return (s[-1] - s[0]) / (n * dt)


def test_clock_slope_follows_the_operators_speed(rhythmic, synth1):
    """Replayed at 0.5x and 2x, the clock runs at about half and twice its 1x slope."""
    op = retimed(synth1.demos[4], rhythmic.phase.duration)
    slopes = {f: _kinematic_run(rhythmic, op, ("y", "z"), f) for f in (0.5, 1.0, 2.0)}
    assert slopes[1.0] / rhythmic.phase.omega == pytest.approx(1.0, abs=0.1)
    assert slopes[0.5] / slopes[1.0] == pytest.approx(0.5, abs=0.1)
    assert slopes[2.0] / slopes[1.0] == pytest.approx(2.0, abs=0.2)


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
    """Commands stay finite and within limits; on a switch the agent's velocity is continuous."""
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(seed)
    agent = AgentSynchronized(model, axes, velocity_limit=1e4, tracking_threshold=None, tracking_gain=0.0)
    x = np.array(model.start, dtype=float)
    agent.reset(x)
    op = [model.dof_index(a) for a in axes]
    switch = set(rng.choice(np.arange(20, 400), size=4, replace=False).tolist())
    free = np.setdiff1d(np.arange(model.n_dofs), op)
    prev, jumps, ordinary = None, [], [0.0]
    for i in range(400):
        if i in switch:
            agent.set_autonomous(not agent.autonomous)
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
    agent = AgentSynchronized(rhythmic, ["y"], tracking_threshold=1.0)
    stuck = np.array(rhythmic.start, dtype=float)
    agent.reset(stuck)
    agent.set_autonomous(True)
    for _ in range(2000):
        agent.step(stuck, 1e-3)  # the slave never moves
    s = agent.s
    for _ in range(200):
        agent.step(stuck, 1e-3)
    assert agent.halted and agent.s == s


def test_discrete_clock_decreases(discrete):
    demo = reaching_demos(3)[0]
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



"""The clock's evidence beyond Table 1 (the operator's velocity) and the agents' coupling to the slave."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim.data.synth import synthesize
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized
from teleprim.sharing.clock import ClockEstimator

from helpers import hole_bottoms

SLOW = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def rhythmic():
    return teleprim.learn(synthesize(5, seed=1).demos[:4], kind="rhythmic")


@pytest.fixture(scope="module")
def holes(rhythmic):
    """Per hole: the phase grid around its insertion and the mean path's y there."""
    s = np.linspace(0.0, 2 * np.pi, 4001)
    S = np.broadcast_to(s.reshape(1, -1, 1), (3, s.size, 1))
    y = rhythmic.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0][1]
    return s, y, hole_bottoms(s, y, gap=0.5)


@SLOW
@given(hole=st.integers(0, 3), level=st.floats(0.25, 0.75), speed=st.floats(15.0, 80.0))
def test_lowering_and_lifting_at_the_same_height_put_the_clock_on_their_sides(rhythmic, holes, hole, level, speed):
    """y alone at one height: lowering puts the clock on the descent, lifting on the withdrawal."""
    s, y, picked = holes
    i = picked[hole]
    # The descent crossing of the height before the bottom, the withdrawal crossing after it.
    lo, hi = i, i
    top = min(y[max(i - 400, 0):i].max(), y[i:i + 400].max())
    h = y[i] + level * (top - y[i])
    while lo > 0 and y[lo] < h:
        lo -= 1
    while hi < s.size - 1 and y[hi] < h:
        hi += 1
    middle = 0.5 * (s[lo] + s[hi])
    half = int(np.ceil((s[hi] - s[lo]) / 2e-4)) + 200
    sides = {}
    for sign in (-1.0, 1.0):
        clock = ClockEstimator(rhythmic, [1], window=half, lookback=half, sigma_s=1.0, velocity_evidence=True)
        clock.start(rhythmic.start)
        clock.s = middle
        x = np.array([0.0, h, 0.0])
        clock.velocity = np.array([0.0, sign * speed, 0.0])
        sides[sign] = clock.best_sample(x)
    assert sides[-1.0] < middle < sides[1.0]


def _blocked(agent, model, steps=3000):
    stuck = np.array(model.start, dtype=float)
    agent.reset(stuck)
    agent.set_autonomous(True)
    cmds, coupled = [], []
    for _ in range(steps):
        cmds.append(np.abs(agent.step(stuck, 1e-3)).max())  # the slave never moves: a wall
        coupled.append(agent.coupled)
    return np.array(cmds), np.array(coupled)


@pytest.mark.parametrize("cls", [AgentSynchronized, HumanSynchronized])
def test_a_blocked_slave_is_not_pressed_on(rhythmic, cls):
    """During a tracking halt the DMP follows the slave: commands are 0, apart from short retries."""
    kw = {"velocity_limit": 200.0, "tracking_threshold": 1.0, "coupling": True}
    cmds, coupled = _blocked(cls(rhythmic, ["y"], **kw), rhythmic)
    first = int(np.argmax(coupled))
    assert coupled.any() and np.all(cmds[coupled] == 0.0)
    assert np.mean(cmds[first:] > 1.0) < 0.1  # pushing only while it tries again
    # Without the coupling the agent keeps commanding at least gain * threshold into the wall.
    old, _ = _blocked(cls(rhythmic, ["y"], **{**kw, "coupling": False}), rhythmic)
    assert np.mean(old[first:] > 1.0) > 0.9


@pytest.mark.parametrize("lag_test", ["progress", "band"])
def test_human_synchronized_waits_for_an_operator_still_in_the_hole(rhythmic, holes, lag_test):
    """At the withdrawal phase with the operator's y still at the bottom, the clock waits (and not
    for ever), by either lag test; without waiting it runs at the learned pace."""
    s, y, picked = holes
    i = picked[1]
    j = i + int(np.argmax(np.diff(y[i:i + 400])))  # where the mean path rises fastest
    x = np.array([40.0, y[i], -30.0])
    for wait in ("default", None):
        agent = HumanSynchronized(rhythmic, ["y"], start_phase=float(s[j]), wait_for_operator=wait,
                                  lag_test=lag_test)
        agent.reset(x)
        for _ in range(500):
            agent.step(x, 1e-3)
        if wait is None:
            assert agent.s == pytest.approx(s[j] + 0.5 * rhythmic.phase.omega, abs=1e-9)
        else:
            # It ran on for a moment (the band is wide where the lift starts), then stopped.
            waited = agent.s
            assert agent.waiting and waited - s[j] < 0.25 * rhythmic.phase.omega
            for _ in range(int(agent.max_wait * 1000) + 500):
                agent.step(x, 1e-3)
            assert not agent.waiting and agent.s > waited + 0.2 * rhythmic.phase.omega

"""The agent does not drag a peg that the operator holds in a bore out sideways (``bores``,
the agent-synchronized default in a session since stop 28; docs/held_out_clock.md section 18).

The case is ``bench/sharing_quality.py --settings held``'s seed 101 (bench seed 1, y at 1x):
the operator lifts slowly out of hole 1, while the model's z already leaves (the demos' lifts
are spread in phase, so their blend moves z while its y has risen 0.4 mm). A clock handed the
operator's true phase collides there too (section 16.6): the agent's z pressed the peg into
the bore's wall.
"""

from __future__ import annotations

import numpy as np
import pytest
from bench_cases import held_case
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized, session_bores
from teleprim.task.rig import Rig


@pytest.fixture(scope="module")
def held101():
    """``bench/sharing_quality.py``'s held case of generator seed 101."""
    return held_case(101)


def test_the_session_inserts_every_hole_with_the_hold_and_collides_without(held101):
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = held101
    with_hold = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",)).metrics()
    without = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",),
                          agent_options={"bores": None}).metrics()
    assert with_hold["settings"]["bores"]["holes"] == rig.holes.tolist()
    assert without["settings"]["bores"] is None
    assert with_hold["success"] and with_hold["holes_inserted"] == [0, 1, 2, 3]
    assert without["collisions"] >= 1 and not without["success"]


def test_only_the_agent_that_follows_the_operator_holds_by_default(held101):
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = held101
    r = run_session(model, "human-sync", rig, ReplayOperator(op, 1.0), ("y",), max_time=0.05)
    assert r.metrics()["settings"]["bores"] is None


def _agent_in_bore(model, rig, depth, centre_offset, toward, autonomous=False, cls=AgentSynchronized):
    """An agent given ``rig``'s bores, its slave ``depth`` below the plate (negative: above it),
    ``centre_offset`` from hole 0's centre on x, with a DMP state 3 mm from the slave on x and
    moving at 100 mm/s there (both towards the centre or both away from it), at the slave
    and at rest on z."""
    position = np.array(model.start, dtype=float)
    position[0] = rig.holes[0, 0] + centre_offset
    position[2] = rig.holes[0, 1]
    position[1] = rig.plate_height - depth
    agent = cls(model, ["y"], velocity_limit=250.0, bores=rig)
    agent.reset(position)
    away = -1.0 if toward else 1.0
    agent.x = position.copy()
    agent.x[0] += away * 3.0 * np.sign(centre_offset)
    agent.v = np.zeros(3)
    agent.v[0] = away * 100.0 * np.sign(centre_offset)
    agent.set_autonomous(autonomous)
    return agent, position


@settings(max_examples=40, deadline=None)
@given(depth=st.floats(0.01, 20.0), offset=st.floats(0.5, 3.5), side=st.sampled_from([-1.0, 1.0]),
       toward=st.booleans(), dt=st.sampled_from([1e-3, 2e-3, 1e-2]))
def test_in_a_bore_a_command_away_from_its_centre_is_held_and_any_other_is_not(held101, depth, offset, side,
                                                                                toward, dt):
    """The same agent and state without bores gives the command; with them, it is zero (and
    the DMP's x, z at the slave, at rest) exactly when that command moves the peg away from
    hole 0's centre, else the same to the bit."""
    rig, model, _ = held101
    agent, position = _agent_in_bore(model, rig, depth, side * offset, toward=toward)
    free = AgentSynchronized(model, ["y"], velocity_limit=250.0)
    free.reset(position)
    free.x, free.v, free.s = agent.x.copy(), agent.v.copy(), agent.s
    expected = free.step(position, dt)
    cmd = agent.step(position, dt)
    if (position[0] - rig.holes[0, 0]) * expected[0] + (position[2] - rig.holes[0, 1]) * expected[2] > 0:
        assert np.array_equal(cmd, np.zeros(3))
        assert np.array_equal(agent.x[[0, 2]], position[[0, 2]])
        assert np.array_equal(agent.v[[0, 2]], np.zeros(2))
    else:
        assert np.array_equal(cmd, expected)
        assert np.array_equal(agent.x, free.x)


@settings(max_examples=30, deadline=None)
@given(depth=st.floats(0.01, 20.0), offset=st.floats(0.5, 3.5), side=st.sampled_from([-1.0, 1.0]))
def test_in_a_bore_moving_away_at_the_control_period_is_held(held101, depth, offset, side):
    rig, model, _ = held101
    agent, position = _agent_in_bore(model, rig, depth, side * offset, toward=False)
    assert np.array_equal(agent.step(position, 1e-3), np.zeros(3))


@settings(max_examples=30, deadline=None)
@given(depth=st.floats(0.01, 20.0), offset=st.floats(0.5, 3.5), side=st.sampled_from([-1.0, 1.0]))
def test_in_a_bore_a_command_towards_its_centre_goes_on(held101, depth, offset, side):
    rig, model, _ = held101
    agent, position = _agent_in_bore(model, rig, depth, side * offset, toward=True)
    cmd = agent.step(position, 1e-3)
    assert -side * cmd[0] > 1.0  # mm/s towards the centre: the pull to the DMP's state
    assert np.all(np.isfinite(cmd)) and np.all(np.abs(cmd) <= 250.0)


@pytest.mark.parametrize("case", ["above the plate", "autonomous", "no bores"])
def test_above_the_plate_in_autonomy_or_without_bores_the_agent_moves_away(held101, case):
    rig, model, _ = held101
    if case == "no bores":
        agent, position = _agent_in_bore(model, rig, 5.0, 2.0, toward=False)
        agent = AgentSynchronized(model, ["y"], velocity_limit=250.0)
        agent.reset(position)
        agent.x, agent.v = position + np.array([3.0, 0.0, 0.0]), np.array([100.0, 0.0, 0.0])
    else:
        agent, position = _agent_in_bore(model, rig, -1.0 if case == "above the plate" else 5.0, 2.0,
                                         toward=False, autonomous=case == "autonomous")
    cmd = agent.step(position, 1e-3)
    assert cmd[0] > 1.0  # away from hole 0's centre, towards the DMP's state
    assert np.all(np.isfinite(cmd)) and np.all(np.abs(cmd) <= 250.0)


def test_the_human_synchronized_agent_holds_when_given_bores(held101):
    rig, model, _ = held101
    agent, position = _agent_in_bore(model, rig, 2.0, 2.0, toward=False, cls=HumanSynchronized)
    assert np.array_equal(agent.step(position, 1e-3), np.zeros(3))


def test_a_session_passes_its_rig_where_the_model_has_its_axes(held101):
    rig, model, _ = held101
    assert session_bores(rig, model.names) is rig
    assert session_bores(rig, ("x", "y")) is None


@pytest.mark.parametrize("bad", ["rig", {"holes": [[0, 0]]}, "other axes"])
def test_bad_bores_are_refused(held101, bad):
    rig, model, _ = held101
    if bad == "other axes":
        bad = Rig(holes=rig.holes, plane_axes=("a", "z"), insert_axis="y")
    with pytest.raises(ArgumentError, match="bores"):
        AgentSynchronized(model, ["y"], bores=bad)

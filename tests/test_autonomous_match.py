"""Into full autonomy from where the slave is (``AgentSynchronized(autonomous_match=)``,
docs/held_out_clock.md section 21).

At the switch the agent also takes the operator's axes, from where the operator left them. The
clock's lead may be past the descent there, and the estimate with it (``autonomous_start`` goes
back no further than the estimate): the DMP then starts its descent from the operator's carry,
31 mm above where its clock is, and the withdrawal lifts it before the peg is in. With
``autonomous_match`` the clock goes back, a quarter of a cycle at most, to the latest phase
where the mean path on every axis is within 1 mm of its closest to the DMP's state, when at the
clock it is more than ``autonomous_match`` mm (5, the default from stop 30) off on some axis.

The run is ``bench/sharing_quality.py --settings hard``'s seed 203 (bench seed 3), y at 1x,
autonomy from half-way.
"""

from __future__ import annotations

import numpy as np
import pytest
from bench_cases import hard_case

from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized


@pytest.fixture(scope="module")
def hard203():
    return hard_case(203)


def _run(case, **options):
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = case
    return run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",), autonomous_after=0.5,
                       agent_options=options).metrics()


def test_matching_the_slave_inserts_the_hole_after_the_switch(hard203):
    m = _run(hard203)  # the default
    assert m["success"] and m["holes_inserted"] == [0, 1, 2, 3]
    assert m["settings"]["autonomous_match"] == 5.0


def test_without_it_the_descent_from_the_carry_misses_hole_2(hard203):
    m = _run(hard203, autonomous_match=None)
    assert 2 not in m["holes_inserted"] and m["settings"]["autonomous_match"] is None


def test_the_start_goes_back_only_when_the_dmp_is_off_the_path(hard203):
    """At a phase of the mean path the start stays; with the DMP's y 30 mm above the path
    there, it goes back to where the path is that high (and no further than a quarter cycle)."""
    _rig, model, _op = hard203
    agent = AgentSynchronized(model, ["y"], autonomous_match=5.0)
    agent.reset(np.asarray(model.start, dtype=float))
    s = 2 * np.pi * 0.64
    f = agent.frame
    world = lambda ph: f.goal + f.scale * (model.envelope_on(np.array([ph]))[:, 0, 0] - model.goal)  # noqa: E731
    agent.x = world(s).copy()
    assert agent._matching_start(s, 5.0) == s
    agent.x[1] += 30.0
    back = agent._matching_start(s, 5.0)
    assert s - 0.25 * 2 * np.pi <= back < s
    assert np.abs(world(back) - agent.x).max() <= np.abs(world(s) - agent.x).max() - 5.0


@pytest.mark.parametrize("bad", [-1.0, float("nan"), True, "5"])
def test_autonomous_match_refuses_what_is_not_a_distance(hard203, bad):
    with pytest.raises(ArgumentError):
        AgentSynchronized(hard203[1], ["y"], autonomous_match=bad)


def test_on_a_discrete_movement_the_start_goes_back_in_its_own_phase(discrete, monkeypatch):
    """A discrete phase runs down from 1: going back is towards 1, and no further than its
    start. (The reaching demos move 3 mm in their first 40 %: the slack is scaled to them.)"""
    monkeypatch.setattr(AgentSynchronized, "MATCH_SLACK", 0.02)
    names = list(discrete.names)
    agent = AgentSynchronized(discrete, [names[0]], autonomous_match=0.05)
    agent.reset(np.asarray(discrete.start, dtype=float))
    phase = discrete.phase
    s = float(phase.from_progress(0.3))
    f = agent.frame
    world = lambda ph: f.goal + f.scale * (discrete.envelope_on(np.array([ph]))[:, 0, 0] - discrete.goal)  # noqa: E731
    agent.x = world(float(phase.from_progress(0.1))).copy()  # the DMP where the path was at progress 0.1
    assert agent._matching_start(s, 10.0) == s  # within the gap: kept
    back = agent._matching_start(s, 0.05)
    assert s < back <= 1.0  # earlier in the movement: a larger phase
    assert 0.05 <= float(phase.to_progress(back)) <= 0.15

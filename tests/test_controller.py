"""SharedController (sharing/controller.py): run_loop's cycle one call at a time.

Driven cycle by cycle with a replay operator's commands, it gives run_loop's record to the
bit in every mode; authority and mode change between cycles; a held cycle leaves the agent
where it was; no input makes it emit NaN or exceed the velocity limit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleprim.errors import TeleprimError
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.controller import SharedController
from teleprim.sharing.loop import TRACKING_THRESHOLD, VELOCITY_LIMIT
from teleprim.sharing.roles import SessionContext
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.registry import SLAVES
from teleprim.sim.session import SLAVE_SPEED_MARGIN, run_session

from helpers import KinematicSlave

DT = 1e-3


@pytest.fixture
def kinematic(monkeypatch):
    monkeypatch.setitem(SLAVES, "kinematic", KinematicSlave)


@pytest.fixture(scope="module")
def held_out(synth1):
    return synth1.demos[4]


def _drive(model, rig, recording, mode, axes, n_max, speed=1.0, switch_at=None, slave=KinematicSlave):
    """The loop of run_session, written as a live loop would: slave, operator, controller."""
    x0 = np.asarray(recording.X[0], float)
    the_slave = slave(rig, model.names, x0, DT, SLAVE_SPEED_MARGIN * VELOCITY_LIMIT)
    operator = ReplayOperator(recording, speed)
    controller = SharedController(model, mode, axes, bores=rig)
    names = tuple(model.names)
    operator.reset(x0, SessionContext(dt=DT, rng=np.random.default_rng(0), names=names,
                                      operator_axes=controller.operator_axes,
                                      operator_only=controller.mode.operator_only))
    controller.reset(x0)
    rows = {"X": [], "VO": [], "VA": [], "S": []}
    for i in range(n_max):
        t = i * DT
        if switch_at is not None and t >= switch_at and not controller.autonomous:
            controller.set_autonomous(True)
        pos = the_slave.position
        cmd = operator.command(t, pos, the_slave.contact_force) if not controller.autonomous else np.zeros(3)
        step = controller.step(pos, cmd, DT)
        the_slave.step(step.velocity, DT)
        for key, value in zip(rows, (pos, step.v_operator, step.v_agent, step.s), strict=True):
            rows[key].append(value)
        if controller.finished() if controller.autonomous else operator.done(t):
            break
    return {k: np.array(v) for k, v in rows.items()}


@pytest.mark.parametrize("mode, axes, switch", [
    ("agent-sync", ("y",), None),
    ("agent-sync", ("x", "y"), None),
    ("human-sync", ("y",), None),
    ("human-only", (), None),
    ("agent-sync", ("y",), 0.5),
    ("autonomous", (), None),
])
def test_cycle_by_cycle_it_is_run_loop_to_the_bit(rhythmic, synth1, held_out, kinematic, mode, axes, switch):
    rec = held_out
    span = float(rec.t[-1] - rec.t[0])
    res = run_session(rhythmic, mode, synth1.rig, None if mode == "autonomous" else ReplayOperator(rec, 1.0),
                      operator_axes=axes, autonomous_after=switch, start=rec.X[0], slave="kinematic")
    mine = _drive(rhythmic, synth1.rig, rec, mode, axes, n_max=res.t.size + 10,
                  switch_at=None if switch is None else switch * span)
    assert mine["X"].shape == res.X.shape  # the same number of cycles: it ends where run_loop does
    np.testing.assert_array_equal(mine["X"], res.X)
    np.testing.assert_array_equal(mine["VO"], res.v_operator)
    np.testing.assert_array_equal(mine["VA"], res.v_agent)
    np.testing.assert_array_equal(mine["S"], res.s)


def test_on_the_mujoco_slave_too(rhythmic, synth1, held_out):
    from teleprim.sim.mujoco.slave import MujocoSlave

    res = run_session(rhythmic, "agent-sync", synth1.rig, ReplayOperator(held_out, 1.0), operator_axes=("y",),
                      start=held_out.X[0], max_time=1.5)
    mine = _drive(rhythmic, synth1.rig, held_out, "agent-sync", ("y",), n_max=res.t.size, slave=MujocoSlave)
    np.testing.assert_array_equal(mine["X"], res.X)
    np.testing.assert_array_equal(mine["S"], res.s)


def test_a_new_mode_starts_its_agent_from_where_the_slave_is(rhythmic, held_out):
    c = SharedController(rhythmic, "human-only")
    x = np.asarray(held_out.X[0], float)
    c.reset(x)
    assert c.agent is None and np.isnan(c.s)
    assert c.gamma.tolist() == [1.0, 1.0, 1.0]
    here = np.asarray(held_out.X[len(held_out.t) // 3], float)
    c.configure(mode="agent-sync", operator_axes=["y"])
    assert c.gamma.tolist() == [0.0, 1.0, 0.0] and c.operator_axes == ("y",)
    step = c.step(here, np.zeros(3), DT)
    assert c.agent is not None
    # the new agent's clock starts where a session's agent would, started at that position
    fresh = AgentSynchronized(rhythmic, ["y"], velocity_limit=VELOCITY_LIMIT, tracking_threshold=TRACKING_THRESHOLD)
    fresh.reset(here)
    fresh.step(here, DT)
    assert step.s == fresh.s
    assert step.v_agent[1] == 0.0  # the operator's axis


def test_gamma_alone_keeps_the_agent_and_blends_the_operator_in(rhythmic, held_out):
    c = SharedController(rhythmic, "agent-sync", ("y",))
    x = np.asarray(held_out.X[0], float)
    c.reset(x)
    agent = c.agent
    c.configure(gamma={"x": 0.25})
    assert c.agent is agent
    assert c.gamma.tolist() == [0.25, 1.0, 0.0]
    step = c.step(x, [40.0, 10.0, 30.0], DT)
    assert step.v_operator.tolist() == [10.0, 10.0, 0.0]
    np.testing.assert_array_equal(step.velocity, step.v_operator + np.array([0.75, 0.0, 1.0]) * step.v_agent)


def test_a_refused_change_changes_nothing(rhythmic, held_out):
    c = SharedController(rhythmic, "agent-sync", ("y",))
    c.reset(held_out.X[0])
    before = (c.mode, c.operator_axes, c.gamma.copy(), c.agent)
    for kwargs in ({"gamma": {"y": 1.5}}, {"gamma": {"w": 0.5}}, {"operator_axes": ["q"]},
                   {"mode": "warp-speed"}, {"mode": "agent-sync", "operator_axes": []},
                   {"gamma": [0.1, float("nan"), 0.0]}):
        with pytest.raises(TeleprimError):
            c.configure(**kwargs)
        assert (c.mode, c.operator_axes, c.agent) == (before[0], before[1], before[3])
        np.testing.assert_array_equal(c.gamma, before[2])


def test_human_only_has_no_agent_to_hand_over_to(rhythmic, held_out):
    c = SharedController(rhythmic, "human-only")
    c.reset(held_out.X[0])
    with pytest.raises(TeleprimError, match="no agent"):
        c.set_autonomous(True)


def test_autonomy_asked_for_before_a_rebuild_survives_it(rhythmic, held_out):
    c = SharedController(rhythmic, "agent-sync", ("y",))
    c.reset(held_out.X[0])
    c.set_autonomous(True)
    c.configure(mode="human-sync")
    step = c.step(held_out.X[0], np.zeros(3), DT)
    assert step.autonomous and c.autonomous


def test_a_held_cycle_leaves_the_agent_where_it_was(rhythmic, held_out):
    positions = np.asarray(held_out.X[:400:4], float)
    a = SharedController(rhythmic, "agent-sync", ("y",))
    b = SharedController(rhythmic, "agent-sync", ("y",))
    a.reset(positions[0])
    b.reset(positions[0])
    out_a, out_b = [], []
    for i, p in enumerate(positions):
        if i == 50:
            for _ in range(30):  # the operator is gone for 30 cycles
                held = a.hold(p)
                assert not held.velocity.any() and held.s == a.s
        out_a.append(a.step(p, np.zeros(3), DT).velocity)
        out_b.append(b.step(p, np.zeros(3), DT).velocity)
    np.testing.assert_array_equal(np.array(out_a), np.array(out_b))


def test_non_finite_input_is_refused(rhythmic, held_out):
    c = SharedController(rhythmic, "agent-sync", ("y",))
    c.reset(held_out.X[0])
    with pytest.raises(TeleprimError, match="v_operator must be finite"):
        c.step(held_out.X[0], [0.0, float("nan"), 0.0], DT)
    with pytest.raises(TeleprimError, match="position must be finite"):
        c.step([0.0, float("inf"), 0.0], np.zeros(3), DT)
    with pytest.raises(TeleprimError, match="3 entries"):
        c.step(held_out.X[0], [1.0, 2.0], DT)


_finite = st.floats(-1e9, 1e9, allow_nan=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_no_input_makes_it_emit_nan_or_exceed_the_limit(rhythmic, data):
    limit = data.draw(st.floats(1.0, 500.0))
    c = SharedController(rhythmic, data.draw(st.sampled_from(["agent-sync", "human-sync", "autonomous",
                                                                "human-only"])), ("y",), velocity_limit=limit)
    c.reset(data.draw(st.lists(_finite, min_size=3, max_size=3)))
    for _ in range(data.draw(st.integers(1, 25))):
        action = data.draw(st.sampled_from(["step", "step", "step", "hold", "gamma", "mode", "auto"]))
        if action == "gamma":
            c.configure(gamma=data.draw(st.lists(st.floats(0, 1), min_size=3, max_size=3)))
        elif action == "mode":
            c.configure(mode=data.draw(st.sampled_from(["agent-sync", "human-sync", "autonomous", "human-only"])))
        elif action == "auto" and not c.mode.operator_only:
            c.set_autonomous(data.draw(st.booleans()))
        pos = data.draw(st.lists(_finite, min_size=3, max_size=3))
        out = (c.hold(pos) if action == "hold" else
               c.step(pos, data.draw(st.lists(_finite, min_size=3, max_size=3)), DT))
        assert np.all(np.isfinite(out.velocity))
        assert np.all(np.abs(out.velocity) <= limit * (1 + 1e-12))


def test_after_a_pause_resume_starts_the_agent_from_rest_where_the_slave_stopped(rhythmic, held_out):
    positions = np.asarray(held_out.X[:2000:4], float)
    c = SharedController(rhythmic, "autonomous", ())
    c.reset(positions[0])
    x = positions[0].copy()
    for _ in range(300):  # moving: the DMP has a velocity
        x = x + c.step(x, np.zeros(3), DT).velocity * DT
    moving = c.step(x, np.zeros(3), DT).velocity
    assert np.linalg.norm(moving) > 5.0
    s = c.s
    c.hold(x)  # the robot stops here
    held_on = SharedController(rhythmic, "autonomous", ())  # the same agent without resume
    held_on.reset(positions[0])
    y = positions[0].copy()
    for _ in range(301):
        y = y + held_on.step(y, np.zeros(3), DT).velocity * DT
    c.resume(x)
    first = c.step(x, np.zeros(3), DT).velocity
    assert c.s >= s  # the clock goes on from where it was
    # from rest, one cycle of Eq. 1 gives at most a few mm/s, not the velocity of before
    assert np.linalg.norm(first) < 0.2 * np.linalg.norm(moving)
    assert np.linalg.norm(held_on.step(y, np.zeros(3), DT).velocity) > 0.8 * np.linalg.norm(moving)


def test_resume_before_the_agent_is_built_or_without_agent_changes_nothing(rhythmic, held_out):
    c = SharedController(rhythmic, "human-only")
    c.reset(held_out.X[0])
    c.resume(held_out.X[0])
    assert c.agent is None
    with pytest.raises(TeleprimError, match="finite"):
        c.resume([float("nan"), 0.0, 0.0])


def test_a_deferred_controller_waits_for_its_start_and_then_is_the_direct_one_to_the_bit(rhythmic):
    """A deferred controller never starts an agent in step(): while its start is pending the
    agent's axes get zero and the operator's are live; a start built elsewhere (pickled
    without its model, as between processes) switches in between two cycles, and from then
    on it commands what a controller started directly does; a stale start is refused."""
    import pickle

    from teleprim.sharing.controller import dump_agent, load_agent

    p0 = np.array(rhythmic.start, float)
    ctl = SharedController(rhythmic, "agent-sync", ("y",), deferred=True)
    assert ctl.pending
    request = pickle.loads(pickle.dumps(ctl.start_request(p0, 1e-3)))  # plain data: it pickles
    cmd = np.array([5.0, 20.0, -5.0])
    for _ in range(3):
        held = ctl.step(p0, cmd, 1e-3)
        assert np.isnan(held.s) and not np.any(held.v_agent)
        assert held.velocity.tolist() == [0.0, 20.0, 0.0]  # gamma: only y is the operator's
    payload = dump_agent(request.build(rhythmic), rhythmic)
    assert len(payload) < len(pickle.dumps(rhythmic))  # the model is not in it
    p1 = p0 + [0.0, 0.06, 0.0]  # the operator moved y meanwhile
    ctl.configure(mode="human-sync")  # a newer configuration: the start asked for before is stale
    assert not ctl.install(request, load_agent(payload, rhythmic), p1) and ctl.pending
    ctl.configure(mode="agent-sync")
    request = ctl.start_request(p0, 1e-3)
    assert ctl.install(request, load_agent(dump_agent(request.build(rhythmic), rhythmic), rhythmic), p1)
    assert not ctl.pending
    direct = SharedController(rhythmic, "agent-sync", ("y",))
    direct.reset(p0)
    direct.resume(p1)
    x = p1.copy()
    for _ in range(200):
        a, b = ctl.step(x, cmd, 1e-3), direct.step(x, cmd, 1e-3)
        assert a.s == b.s and np.array_equal(a.velocity, b.velocity) and np.array_equal(a.v_agent, b.v_agent)
        x = x + a.velocity * 1e-3
    assert np.any(a.v_agent)

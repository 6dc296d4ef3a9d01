"""The session (sharing/loop.py, sim/session.py): any operator and any slave through their
protocols, the modes' registry, the slave's generic path against its fast one, the settings
each role reports.

The demonstration of issue 12: a test-only slave (a kinematic integrator) and a test-only
operator, each a class here, the slave registered with one line, run by ``run_session``
without any change to the loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from teleprim.errors import TeleprimError
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.loop import MODES, VELOCITY_LIMIT
from teleprim.sharing.roles import Operator, SessionContext, Slave
from teleprim.sim.mujoco.slave import MujocoSlave
from teleprim.sim.operators import ReactiveOperator, ReplayOperator, Subject
from teleprim.sim.registry import SLAVES
from teleprim.sim.session import run_session

from helpers import KinematicSlave

# --- test-only roles ------------------------------------------------------------------------


class AxisTracker:
    """A test-only operator: its axes track a recording (proportional to the error, gain
    ``gain``) and it is done at ``stop`` s; it records what the loop told it."""

    def __init__(self, recording, axes, gain=50.0, stop=None):
        self.rec, self.gain = recording, float(gain)
        self.idx = [recording.names.index(a) for a in axes]
        self.t_rec = recording.t - recording.t[0]
        self.stop = float(self.t_rec[-1]) if stop is None else float(stop)
        self.reset_calls: list[tuple[np.ndarray, SessionContext | None]] = []
        self.done_at: float | None = None

    def reset(self, position, context=None) -> None:
        self.reset_calls.append((np.array(position, dtype=float), context))

    def command(self, t, position, force=0.0):
        v = np.zeros(len(position))
        for j in self.idx:
            v[j] = self.gain * (np.interp(t, self.t_rec, self.rec.X[:, j]) - position[j])
        return v

    def done(self, t) -> bool:
        if t >= self.stop and self.done_at is None:
            self.done_at = t
        return t >= self.stop


@pytest.fixture
def kinematic(monkeypatch):
    monkeypatch.setitem(SLAVES, "kinematic", KinematicSlave)  # the one registry line
    return "kinematic"


@pytest.fixture(scope="module")
def held_out(synth1, rhythmic):
    """The held-out demo at the learned pace."""
    from teleprim.evaluation.demo import retimed

    return retimed(synth1.demos[4], rhythmic.phase.duration)


@pytest.mark.slow
def test_a_test_only_slave_and_operator_run_without_touching_the_loop(rhythmic, synth1, held_out, kinematic):
    """Agent-synchronized on y with a kinematic slave: the run ends when the operator says
    so, the recorded path is Eq. 3's merged command integrated, the operator drives y and
    the agent the rest, and the agent's axes follow the model through every hole."""
    op = AxisTracker(held_out, ["y"])
    assert isinstance(op, Operator)
    r = run_session(rhythmic, "agent-sync", synth1.rig, op, ("y",), start=held_out.X[0], slave=kinematic)
    dt = r.settings["dt"]
    # It ended when the operator said done, at the first cycle at or past its stop.
    assert op.done_at is not None and r.t[-1] == op.done_at
    assert r.t.size == int(np.ceil(op.stop / dt)) + 1
    # The loop passed the operator its start and the session's context.
    (x0, ctx), = op.reset_calls
    assert np.array_equal(x0, held_out.X[0]) and ctx.dt == dt and not ctx.operator_only
    assert ctx.operator_axes == ("y",) and ctx.names == tuple(rhythmic.names)
    # Eq. 3 per axis, integrated by the slave: x[i+1] = x[i] + (v_op + (1 - gamma) v_agent) dt.
    iy = rhythmic.dof_index("y")
    gamma = np.zeros(rhythmic.n_dofs)
    gamma[iy] = 1.0
    merged = r.v_operator + (1.0 - gamma) * r.v_agent
    np.testing.assert_allclose(r.X[1:], r.X[:-1] + merged[:-1] * dt, rtol=0, atol=1e-9)
    assert np.all(r.v_agent[:, iy] == 0.0)
    # The operator's column is its own command (clamped), on its axis only.
    cmd = np.array([AxisTracker(held_out, ["y"]).command(t, x) for t, x in zip(r.t, r.X, strict=True)])
    np.testing.assert_array_equal(r.v_operator[:, iy], np.clip(cmd[:, iy], -VELOCITY_LIMIT, VELOCITY_LIMIT))
    assert np.all(r.v_operator[:, [i for i in range(rhythmic.n_dofs) if i != iy]] == 0.0)
    # The agent's axes follow the model: its clock keeps the operator's (learned) pace (fitted
    # over the run: at its end the lead parks the clock at the next cycle's first hole, 0.065
    # of a cycle on, tests/test_clock.py) and the kinematic path passes through every hole
    # without touching the plate.
    m = r.metrics()
    assert np.polyfit(r.t, r.s, 1)[0] / r.learned_rate == pytest.approx(1.0, abs=0.1)
    assert m["clock"]["relative_slope"] == pytest.approx(1.0, abs=0.15)
    assert m["holes_inserted"] == [0, 1, 2, 3] and m["collisions"] == 0


@pytest.mark.slow
def test_an_autonomous_run_on_the_test_slave_is_one_learned_cycle(rhythmic, synth1, kinematic):
    r = run_session(rhythmic, "autonomous", synth1.rig, slave=kinematic)
    assert r.s[-1] - r.s[0] == pytest.approx(2 * np.pi, abs=0.01)
    assert r.execution_time == pytest.approx(rhythmic.phase.duration, rel=0.01)
    assert r.events.n_inserted == 4


class _ProtocolOnly:
    """A slave seen through the Slave protocol only (no fast interface)."""

    def __init__(self, inner: MujocoSlave):
        self.inner = inner

    position = property(lambda self: self.inner.position)
    contact_force = property(lambda self: self.inner.contact_force)
    events = property(lambda self: self.inner.events)

    def step(self, velocity, dt=None):
        self.inner.step(velocity, dt)


@pytest.mark.parametrize("mode,make", [
    ("agent-sync", lambda d, m: ReplayOperator(d, 2.0)),
    ("human-only", lambda d, m: None)])
def test_the_slaves_generic_path_is_its_fast_path_bit_for_bit(rhythmic, synth1, held_out, mode, make):
    """Without read_position/advance the loop goes through position/step: the same run."""
    def operator():
        op = make(held_out, rhythmic)
        return op if op is not None else ReactiveOperator(synth1.rig, rhythmic.names,
                                                          Subject.draw(np.random.default_rng(2)))

    def protocol_only(rig, names, start, dt, velocity_limit):
        s = _ProtocolOnly(MujocoSlave(rig, names, start, dt=dt, velocity_limit=velocity_limit))
        assert isinstance(s, Slave) and not hasattr(s, "advance")
        return s

    fast = run_session(rhythmic, mode, synth1.rig, operator(), ("y",), seed=2, max_time=2.0)
    slow = run_session(rhythmic, mode, synth1.rig, operator(), ("y",), seed=2, max_time=2.0, slave=protocol_only)
    for name in ("t", "s", "X", "v_operator", "v_agent", "force", "autonomous"):
        assert getattr(fast, name).tobytes() == getattr(slow, name).tobytes(), name
    assert fast.events == slow.events and fast.settings == slow.settings


def test_modes_say_who_drives_which_axis():
    names, axes = ("x", "y", "z"), ("y",)
    assert list(MODES) == ["agent-sync", "human-sync", "autonomous", "human-only"]
    assert MODES["agent-sync"].gamma(names, axes).tolist() == [0.0, 1.0, 0.0]
    assert MODES["human-sync"].gamma(names, axes).tolist() == [0.0, 1.0, 0.0]
    assert MODES["autonomous"].gamma(names, axes).tolist() == [0.0, 0.0, 0.0]
    assert MODES["human-only"].gamma(names, axes).tolist() == [1.0, 1.0, 1.0]
    assert [m.operator_only for m in MODES.values()] == [False, False, False, True]
    assert [m.needs_operator for m in MODES.values()] == [True, True, False, True]
    assert [m.follows_operator for m in MODES.values()] == [True, False, False, False]


def test_the_settings_each_role_reports_keep_their_keys_and_order(rhythmic, synth1, held_out):
    """M.json's settings: the session's, then the clock's (agent-sync), then the agent's."""
    r = run_session(rhythmic, "agent-sync", synth1.rig, ReplayOperator(held_out, 2.0), ("y",), max_time=0.05)
    assert list(r.settings) == [
        "kind", "dt", "seed", "operator_axes", "operator", "speed", "autonomous_after", "velocity_limit",
        "tracking_threshold", "N", "delta", "Delta", "N2", "sigma_s", "lookback", "min_gain", "period", "average",
        "position_noise", "velocity_evidence", "velocity_noise", "skip_slack", "estimator", "lead", "lead_pace",
        "lead_descent", "start_noise", "filter_options",
        "coupling", "retry", "tracking_gain", "bores", "shared_halt", "autonomous_match"]
    assert r.settings["operator"] == "replay" and r.settings["speed"] == 2.0
    assert r.settings["bores"] == {"insert_axis": "y", "plate_height": synth1.rig.plate_height,
                                   "holes": synth1.rig.holes.tolist()}
    h = run_session(rhythmic, "human-only", synth1.rig,
                    ReactiveOperator(synth1.rig, rhythmic.names, Subject.draw(np.random.default_rng(0))),
                    max_time=0.05)
    assert h.settings["operator"] == "reactive" and h.settings["speed"] is None
    assert h.settings["operator_axes"] == list(rhythmic.names) and "coupling" not in h.settings
    header, cols = h.columns()
    assert header[-1] == "mode" and set(cols[-1].tolist()) == {"human"}


def test_a_given_agent_replaces_the_modes(rhythmic, synth1, held_out, kinematic):
    agent = AgentSynchronized(rhythmic, ["y"], window=500)
    r = run_session(rhythmic, "agent-sync", synth1.rig, AxisTracker(held_out, ["y"], stop=0.3), ("y",),
                    start=held_out.X[0], slave=kinematic, agent=agent)
    assert r.settings["N"] == 500 and agent.s == r.s[-1]


def test_bad_roles_are_refused_with_one_line(rhythmic, synth1):
    with pytest.raises(TeleprimError, match="lacks command, done"):
        run_session(rhythmic, "human-only", synth1.rig, object.__new__(type("Half", (), {"reset": lambda s, p: 0})))
    with pytest.raises(TeleprimError, match="slave must be one of mujoco"):
        run_session(rhythmic, "autonomous", synth1.rig, slave="ros3")
    with pytest.raises(TeleprimError, match="mode must be one of"):
        run_session(rhythmic, "shared", synth1.rig)

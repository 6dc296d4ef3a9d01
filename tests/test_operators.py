"""The simulated operators (sim/operators.py) as the loop sees them: one reset signature with
the session's context, and the reactive operator's states. The replay's block plan is in
tests/test_replay_plan.py."""

from __future__ import annotations

import numpy as np
import pytest

from teleprim.sharing.roles import Operator, SessionContext
from teleprim.sim import operators as ops
from teleprim.sim.operators import ReactiveOperator, ReplayOperator, Subject

NAMES = ("x", "y", "z")


def _context(seed: int = 0, operator_only: bool = True, dt: float = 1e-3) -> SessionContext:
    return SessionContext(dt=dt, rng=np.random.default_rng(seed), names=NAMES,
                          operator_axes=NAMES if operator_only else ("y",), operator_only=operator_only)


def _run(op: ReactiveOperator, x: np.ndarray, n: int, dt: float = 1e-3, force=lambda x: 0.0):
    """Integrate the operator's command on an ideal slave for ``n`` cycles."""
    V = []
    for i in range(n):
        v = op.command(i * dt, x, force(x))
        V.append(v)
        x = x + v * dt
    return x, np.array(V)


@pytest.fixture
def subject():
    return Subject.draw(np.random.default_rng(5))


def test_both_operators_implement_the_protocol_with_one_reset(synth1, subject):
    replay = ReplayOperator(synth1.demos[4], 2.0)
    reactive = ReactiveOperator(synth1.rig, NAMES, subject)
    for op in (replay, reactive):
        assert isinstance(op, Operator)
        op.reset(synth1.demos[4].X[0], _context())
    assert replay.duration == pytest.approx((synth1.demos[4].t[-1] - synth1.demos[4].t[0]) / 2.0)
    assert np.array_equal(replay.start, synth1.demos[4].X[0])
    assert reactive.duration is None and reactive.start is None
    assert replay.settings() == {"operator": "replay", "speed": 2.0}
    assert reactive.settings() == {"operator": "reactive", "speed": None}


def test_the_reactive_operator_draws_from_the_sessions_stream(synth1, subject):
    """Its noise and pace come from the context's generator: the same seed, the same
    commands; another seed, others; no context is seed 0 at 1 ms, plane its own."""
    x0 = np.array([0.0, 45.0, 0.0])

    def commands(context):
        op = ReactiveOperator(synth1.rig, NAMES, subject)
        op.reset(x0, context)
        return _run(op, x0, 300)[1]

    a, b, c = commands(_context(3)), commands(_context(3)), commands(_context(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(commands(None), commands(_context(0)))


def test_in_a_shared_mode_the_reactive_operator_leaves_the_plane_to_the_agent(synth1, subject):
    x0 = np.array([synth1.rig.holes[0][0] + 30.0, 45.0, synth1.rig.holes[0][1]])
    own = ReactiveOperator(synth1.rig, NAMES, subject)
    own.reset(x0, _context(operator_only=True))
    shared = ReactiveOperator(synth1.rig, NAMES, subject)
    shared.reset(x0, _context(operator_only=False))
    _, v_own = _run(own, x0, 200)
    _, v_shared = _run(shared, x0, 200)
    assert np.abs(v_own[:, [0, 2]]).max() > 1.0  # it steers toward the hole itself
    assert np.all(v_shared[:, [0, 2]] == 0.0)  # the agent's axes


def test_a_blocked_attempt_lifts_and_turns_the_search_by_the_named_angle(synth1, subject):
    """Human-only, aimed beside the hole: lowered onto the plate, it feels the force (late),
    lifts to its hover height and shifts its aim by ``search_step`` in a direction
    SEARCH_TURN further on."""
    rig, sub = synth1.rig, subject.ideal()
    hole = rig.holes[0]
    op = ReactiveOperator(rig, NAMES, sub)
    x = np.array([hole[0], rig.plate_height + 10.0, hole[1]])
    op.reset(x, _context())
    op.state = "descend"
    angle0 = op._search_angle
    # The plate is where the tip would go below the surface (a planar offset: not in the bore).
    x[0] += rig.hole_radius + 3.0
    states = []
    for i in range(3000):
        touching = x[1] <= rig.plate_height + 1e-9
        v = op.command(i * 1e-3, x, 1.0 if touching else 0.0)
        x = x + v * 1e-3
        x[1] = max(x[1], rig.plate_height)  # the plate stops it
        states.append(op.state)
        if op.state == "approach":
            break
    assert "lift" in states and op.state == "approach" and op.attempt == 1
    assert op._search_angle == pytest.approx(angle0 + ops.SEARCH_TURN)
    assert float(np.hypot(*op.offset)) == pytest.approx(sub.search_step)
    assert x[1] >= rig.plate_height + sub.hover - ops.HEIGHT_TOLERANCE - 1e-6


# --- one plane axis its own (Fig. 9's two-axis shared cases) -----------------------------------
def _mixed(axes: tuple[str, ...], seed: int = 0) -> SessionContext:
    return SessionContext(dt=1e-3, rng=np.random.default_rng(seed), names=NAMES, operator_axes=axes,
                          operator_only=False)


@pytest.mark.parametrize(("axes", "own", "agent"), [(("x", "y"), 0, 2), (("y", "z"), 2, 0)])
def test_with_one_plane_axis_its_own_it_steers_that_axis_and_waits_for_the_agents(synth1, subject, axes, own,
                                                                                     agent):
    """It steers its own plane axis to the hole and leaves the other to the agent; it lowers
    only once the agent's axis has brought the peg within reach there and it has settled."""
    rig = synth1.rig
    hole = rig.holes[0]  # (x, z)
    x0 = np.array([hole[0] + 30.0, 45.0, hole[1] + 30.0])
    op = ReactiveOperator(rig, NAMES, subject.ideal())
    op.reset(x0, _mixed(axes))
    x, V = _run(op, x0, 1500)
    assert np.all(V[:, agent] == 0.0)  # the agent's axis
    target = hole[0] if own == 0 else hole[1]
    assert abs(x[own] - target) < 1.0 < abs(x0[own] - target)  # its own axis went to the hole
    assert op.state == "approach"
    assert x[1] > rig.plate_height + 20.0  # the agent's axis is still off the hole: it did not lower
    # The agent brings its axis over the hole: now it lowers.
    x[agent] = hole[1] if agent == 2 else hole[0]
    _, V2 = _run(op, x, 1500)
    assert np.all(V2[:, agent] == 0.0) and V2[:, 1].min() < -1.0 and op.state in ("descend", "dwell", "retract")


@pytest.mark.parametrize("axes", [("x", "y"), ("y", "z")])
def test_a_reactive_operator_on_two_axes_finishes_the_task_with_the_agent(rhythmic, synth1, axes):
    """Human-synchronized with the operator on y and one plane axis: all four holes, where an
    operator that left the whole plane to the agent stopped after the first."""
    from teleprim.evaluation.study import draw_subject
    from teleprim.sim.session import run_session

    op = ReactiveOperator(synth1.rig, rhythmic.names, draw_subject(0, 1))
    r = run_session(rhythmic, "human-sync", synth1.rig, op, axes, seed=1)
    assert r.events.n_inserted == 4 and r.events.collisions == 0 and op.done(r.execution_time)


def test_with_one_plane_axis_its_own_a_later_hole_on_the_coordinate_it_left_is_no_skip(synth1, subject):
    """The synthetic rig's hole 3 has hole 0's x: leaving hole 0 for hole 1 (an x move of the
    agent's), the peg is at hole 3's x before the agent moves; that is no sign that the agent
    took it to hole 3. Once the agent does move it there, it is."""
    rig = synth1.rig
    assert rig.holes[3][0] == rig.holes[0][0] != rig.holes[1][0]
    op = ReactiveOperator(rig, NAMES, subject.ideal())
    x = np.array([rig.holes[0][0], rig.plate_height + 30.0, rig.holes[1][1]])
    op.reset(x, _mixed(("y", "z")))
    op._next_hole(True)  # hole 0 done: now hole 1, the peg still at hole 0's x
    _run(op, x, 1000)
    assert op.hole == 1 and op.missed == []
    # At hole 2 (hole 1's x), the agent moves the peg on in x to hole 3's: hole 2 is given up.
    op2 = ReactiveOperator(rig, NAMES, subject.ideal())
    at2 = np.array([rig.holes[2][0], rig.plate_height + 30.0, rig.holes[1][1]])  # its own z still to go
    op2.reset(at2, _mixed(("y", "z")))
    for _ in range(2):
        op2._next_hole(True)
    _run(op2, at2, 300)
    assert op2.hole == 2
    on = at2.copy()
    on[0] = rig.holes[3][0]
    _run(op2, on, 1500)
    assert op2.missed == [2] and op2.hole == 3


def test_the_perception_noise_is_the_ou_recursion_on_the_sessions_normals(synth1, subject):
    """The drifting perception error, over 3000 cycles (its standard normals come in blocks of
    1024: six of them here), is the Ornstein-Uhlenbeck recursion on the session's generator
    drawn one pair per cycle after the reset's own draws, computed here with numpy arrays;
    and a reused operator's second trial draws from its new generator, not the first's block."""
    x0 = np.array([0.0, 45.0, 0.0])
    n, dt = 3000, 1e-3
    sub = subject
    ref = np.random.default_rng(7)
    noise = ref.normal(0, sub.noise, 2)
    ref.uniform(0, 2 * np.pi)  # the search angle
    ref.normal(0, sub.variability)  # the pace
    ref.normal(0, 2 * sub.variability)  # the first confirmation time
    last = 0.0
    for i in range(n):
        t = (i + 1) * dt  # its own cycle from the times it is called at, as it measures it
        a = min(max(t - last, ops.MIN_CYCLE) / ReactiveOperator.NOISE_TIME, 1.0)
        last = t
        noise = noise + (-a * noise + sub.noise * np.sqrt(2 * a) * ref.normal(0, 1, 2))
    op = ReactiveOperator(synth1.rig, NAMES, sub)
    op.reset(x0, _context(99))
    for i in range(500):  # a first trial on another stream, its block half used
        op.command((i + 1) * dt, x0, 0.0)
    op.reset(x0, _context(7))
    for i in range(n):
        op.command((i + 1) * dt, x0, 0.0)  # at rest: the peg never moves, only the noise does
    assert np.array_equal(np.array(op._noise), noise)

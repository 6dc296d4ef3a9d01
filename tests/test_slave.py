"""Tests of the MuJoCo-simulated slave: velocity servo, plate contacts and task events."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleprim.errors import TeleprimError
from teleprim.sim.mujoco.slave import N_WALL_SIDES, MujocoSlave, plate_boxes
from teleprim.task.rig import Rig

HOLES = [[-40.0, -30.0], [40.0, -30.0], [40.0, 30.0], [-40.0, 30.0]]
RIG = Rig(holes=HOLES)
NAMES = ("x", "y", "z")  # insert axis y in the middle column


@pytest.fixture(scope="module")
def slave() -> MujocoSlave:
    # One compiled model for the module; every test starts with reset().
    return MujocoSlave(RIG, NAMES, [0.0, 10.0, 0.0])


def run(s: MujocoSlave, velocity, n: int) -> np.ndarray:
    """Step ``n`` times at a constant command; tip positions after each step, (n, 3)."""
    out = np.empty((n, 3))
    for i in range(n):
        s.step(velocity)
        out[i] = s.position
    return out


def xyz(x: float, y: float, z: float) -> list[float]:
    return [x, y, z]


# --- velocity servo in free space --------------------------------------------------------


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_free_space_velocity_tracking(slave, axis):
    start = np.array([0.0, 30.0, 0.0])  # 30 mm above the plate, between holes
    slave.reset(start)
    v = np.zeros(3)
    v[axis] = 100.0 if axis != 1 else 20.0  # keep the insert axis clear of the plate
    run(slave, v, 500)
    disp = slave.position - start
    assert slave.time == pytest.approx(0.5)
    assert disp[axis] == pytest.approx(v[axis] * 0.5, rel=0.02)
    assert np.abs(np.delete(disp, axis)).max() < 1e-9
    assert slave.events.collisions == 0


def test_dof_order_is_respected():
    # Columns z, y, x: the command and the position follow dof_names, not the world axes.
    s = MujocoSlave(RIG, ["z", "y", "x"], [5.0, 20.0, -7.0])
    assert np.allclose(s.position, [5.0, 20.0, -7.0])
    run(s, [100.0, 0.0, -50.0], 200)
    assert s.position == pytest.approx([25.0, 20.0, -17.0], rel=0.02)


def test_velocity_limit_is_respected(slave):
    slave.reset([-100.0, 40.0, -60.0])
    P = run(slave, [3000.0, -3000.0, 3000.0], 120)  # 10x the 300 mm/s limit
    speed = np.abs(np.diff(P, axis=0)) / slave.dt
    assert speed.max() <= 300.0 * 1.05
    assert speed[-1] == pytest.approx([300.0] * 3, rel=0.01)


def test_per_dof_velocity_limits():
    s = MujocoSlave(RIG, NAMES, [0.0, 60.0, 0.0], velocity_limit=[50.0, 100.0, 200.0])
    P = run(s, [1e4, 1e4, -1e4], 100)
    speed = np.abs(np.diff(P, axis=0))[-1] / s.dt
    assert speed == pytest.approx([50.0, 100.0, 200.0], rel=0.01)


def test_non_finite_command_means_zero(slave):
    slave.reset([0.0, 30.0, 0.0])
    run(slave, [100.0, 0.0, 0.0], 50)
    moving = slave.position.copy()
    run(slave, [math.nan, math.inf, -math.inf], 50)
    assert np.all(np.isfinite(slave.position))
    assert np.abs(slave.velocity).max() < 1e-6  # stopped
    assert np.abs(slave.position - moving).max() < 1.0  # only the servo's brief lag


# --- the plate stops the peg -------------------------------------------------------------


@pytest.mark.parametrize("speed", [100.0, 300.0, 3000.0])
def test_stops_on_plate_away_from_holes(slave, speed):
    # (0, 0) is 50 mm from every hole; 3000 mm/s is clipped to the 300 mm/s limit.
    slave.reset([0.0, 5.0, 0.0])
    P = run(slave, [0.0, -speed, 0.0], 500)
    ev = slave.events
    assert P[:, 1].min() > RIG.plate_height - 1.0  # no pass-through, even on impact
    assert abs(P[-1, 1] - RIG.plate_height) < 0.05  # at rest on the surface
    assert ev.collisions == 1
    assert ev.contact_steps > 400
    assert slave.contact_force > 0
    assert ev.max_contact_force >= slave.contact_force
    # At rest the contact carries the servo's push, which cannot exceed the force limit.
    assert slave.contact_force <= slave.force_limit * 1.001
    assert ev.holes_inserted == () and ev.missed_holes == (0, 1, 2, 3)


def test_stops_on_a_raised_plate():
    rig = Rig(holes=HOLES, plate_height=12.5)
    s = MujocoSlave(rig, NAMES, [10.0, 20.0, 0.0])
    P = run(s, [0.0, -300.0, 0.0], 300)
    assert P[:, 1].min() > 11.5
    assert P[-1, 1] == pytest.approx(12.5, abs=0.05)
    assert s.events.collisions == 1


def test_lift_off_and_touch_again_is_two_collisions(slave):
    slave.reset([0.0, 3.0, 0.0])
    run(slave, [0.0, -100.0, 0.0], 100)
    run(slave, [0.0, 100.0, 0.0], 100)
    assert slave.contact_force == 0.0
    run(slave, [0.0, -100.0, 0.0], 150)
    assert slave.events.collisions == 2


# --- insertions --------------------------------------------------------------------------


@pytest.mark.parametrize("hole", range(4))
def test_straight_insertion_at_hole_centre(slave, hole):
    a, b = HOLES[hole]
    slave.reset(xyz(a, 5.0, b))
    P = run(slave, [0.0, -100.0, 0.0], 200)  # to ~15 mm below the surface
    ev = slave.events
    assert P[-1, 1] == pytest.approx(-15.0, abs=0.5)
    assert ev.holes_inserted == (hole,)
    assert ev.collisions == 0 and ev.contact_steps == 0 and ev.max_contact_force == 0
    # The tip passes 5 mm below the surface after 10 mm of travel, i.e. about 0.1 s.
    assert ev.insert_times[0] == pytest.approx(0.1, abs=0.005)
    assert ev.missed_holes == tuple(h for h in range(4) if h != hole)


def test_insertion_within_clearance_does_not_collide(slave):
    a, b = HOLES[2]
    off = 0.95 * RIG.clearance
    slave.reset(xyz(a + off, 5.0, b))
    run(slave, [0.0, -100.0, 0.0], 200)
    assert slave.events.holes_inserted == (2,)
    assert slave.events.collisions == 0


@pytest.mark.parametrize("direction", [0.0, math.pi / 4, 2.0])
def test_insertion_beyond_clearance_collides(slave, direction):
    a, b = HOLES[1]
    off = RIG.clearance + 1.0  # the peg's rim lands on the hole's edge
    slave.reset(xyz(a + off * math.cos(direction), 5.0, b + off * math.sin(direction)))
    run(slave, [0.0, -100.0, 0.0], 200)
    ev = slave.events
    assert ev.collisions >= 1
    assert ev.max_contact_force > 0


def test_peg_never_goes_below_hole_bottom(slave):
    a, b = HOLES[3]
    slave.reset(xyz(a, 5.0, b))
    P = run(slave, [0.0, -300.0, 0.0], 500)
    bottom = RIG.plate_height - RIG.hole_depth
    assert P[:, 1].min() > bottom - 1.0
    assert P[-1, 1] == pytest.approx(bottom, abs=0.05)
    ev = slave.events
    assert ev.holes_inserted == (3,)
    assert ev.collisions == 1  # hitting the bottom is a collision


def test_contact_force_balances_the_servo_at_rest(slave):
    # Pressed down and sideways into a hole's bottom and wall (several contacts at once):
    # without gravity, at rest the total contact force equals the actuators' push.
    a, b = HOLES[0]
    slave.reset(xyz(a, -20.0, b))
    run(slave, [200.0, -100.0, 100.0], 300)
    assert slave.data.ncon >= 2
    assert np.abs(slave.velocity).max() < 1.0
    push = np.linalg.norm(slave.data.actuator_force)
    assert slave.contact_force == pytest.approx(push, rel=0.02)
    assert slave.events.max_contact_force >= slave.contact_force


def test_insertion_along_another_axis():
    rig = Rig(holes=HOLES, plane_axes=("x", "y"), insert_axis="z", plate_height=-3.0)
    s = MujocoSlave(rig, ["x", "y", "z"], [40.0, 30.0, 5.0])
    run(s, [0.0, 0.0, -100.0], 200)
    assert s.events.holes_inserted == (2,)
    assert s.events.collisions == 0


# --- reset, state, plate geometry --------------------------------------------------------


@pytest.mark.parametrize(
    "p", [[0.0, 10.0, 0.0], [-40.0, -12.0, -30.0], [123.4, 56.7, -89.0], [1e-3, 0.0, -1e-3]]
)
def test_reset_round_trips_position(slave, p):
    slave.step([100.0, 100.0, 100.0])
    slave.reset(p)
    assert np.allclose(slave.position, p, rtol=0, atol=1e-9)
    assert np.all(slave.velocity == 0)
    assert slave.time == 0.0
    assert slave.events.collisions == 0 and slave.events.holes_inserted == ()
    got = slave.position
    got[:] = 0.0  # a copy, not a live view of the simulation state
    assert np.allclose(slave.position, p, rtol=0, atol=1e-9)


def test_plate_boxes_leave_the_bores_open_and_the_rest_solid():
    boxes = plate_boxes(RIG)
    centres = np.array([c for c, _, _ in boxes])
    halves = np.array([h for _, h, _ in boxes])
    yaws = np.array([y for _, _, y in boxes])

    def solid(p: np.ndarray) -> np.ndarray:
        """Whether each point (shape (n, 3)) is inside some box."""
        d = p[:, None, :] - centres[None]
        c, s = np.cos(yaws), np.sin(yaws)
        u = c * d[..., 0] + s * d[..., 1]  # box-local coordinates (rotated about z)
        w = -s * d[..., 0] + c * d[..., 1]
        local = np.stack([u, w, d[..., 2]], axis=-1)
        return np.any(np.all(np.abs(local) <= halves[None] + 1e-9, axis=-1), axis=1)

    rng = np.random.default_rng(0)
    R, depth = RIG.hole_radius, RIG.hole_depth
    for a, b in HOLES:
        # Inside the round hole, above its bottom: open.
        r = R * np.sqrt(rng.uniform(0, 0.999, 500))
        t = rng.uniform(0, 2 * np.pi, 500)
        z = rng.uniform(-depth + 1e-6, -1e-6, 500)
        assert not solid(np.column_stack([a + r * np.cos(t), b + r * np.sin(t), z])).any()
        # Just outside the polygon (circumradius R / cos(pi / N)), in the plate: solid.
        r_out = R / math.cos(math.pi / N_WALL_SIDES) + 0.01
        p = np.column_stack([a + r_out * np.cos(t), b + r_out * np.sin(t), z])
        assert solid(p).all()
        # Below the hole bottom: solid.
        assert solid(np.array([[a, b, -depth - 1.0]])).all()
    # The plate's top layer between the holes: solid.
    n = 300
    p = np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-20, 20, n), -rng.uniform(0, 25, n)])
    assert solid(p).all()


# --- bad input ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dof_names": ["x", "y"]}, "dof_names"),
        ({"dof_names": ["x", "y", "q"]}, "dof_names"),
        ({"dof_names": ["x", "x", "z"]}, "dof_names"),
        ({"dof_names": "xyz"}, "dof_names"),
        ({"start": [0.0, 1.0]}, "position must have 3 values"),
        ({"start": [0.0, math.nan, 0.0]}, "non-finite"),
        ({"dt": 0.0}, "dt"),
        ({"dt": 0.05}, "dt"),
        ({"velocity_limit": -1.0}, "velocity_limit"),
        ({"velocity_limit": [1.0, 2.0]}, "velocity_limit"),
        ({"force_limit": math.inf}, "force_limit"),
        ({"peg_length": 3.0}, "peg_length"),
        ({"insert_depth": 30.0}, "insert_depth"),
        ({"episode_gap": -1.0}, "episode_gap"),
    ],
)
def test_bad_arguments_raise_one_line_errors(kwargs, match):
    args = {"dof_names": NAMES, "start": [0.0, 10.0, 0.0], **kwargs}
    with pytest.raises(TeleprimError, match=match) as info:
        MujocoSlave(RIG, **args)
    assert "\n" not in str(info.value)


def test_bad_step_and_reset_input(slave):
    slave.reset([0.0, 10.0, 0.0])
    with pytest.raises(TeleprimError, match="velocity must have 3 values"):
        slave.step([1.0, 2.0])
    with pytest.raises(TeleprimError, match="velocity must be numbers"):
        slave.step(["fast", 0, 0])
    with pytest.raises(TeleprimError, match="position must have 3 values"):
        slave.reset(np.zeros((3, 1)))


def test_holes_too_close_for_the_plate():
    # 13 mm apart: a valid rig (holes of 6 mm radius do not overlap), too tight for the plate.
    rig = Rig(holes=[[0.0, 0.0], [13.0, 0.0]])
    with pytest.raises(TeleprimError, match="holes 0 and 1 are 13 mm apart"):
        MujocoSlave(rig, NAMES, [0.0, 10.0, 0.0])


# --- the session's fast path --------------------------------------------------------------


def test_advance_is_step_without_the_check():
    """The loop's path (advance, read_position) against the checked one (step, position):
    the same states and events, bit for bit, through contacts, insertions and bad commands."""
    a, b = MujocoSlave(RIG, NAMES, [-40.0, 4.0, -30.0]), MujocoSlave(RIG, NAMES, [-40.0, 4.0, -30.0])
    rng = np.random.default_rng(7)
    plan = [(0.0, -120.0, 0.0)] * 200 + [(0.0, 80.0, 0.0)] * 200  # into hole 0 and out again
    plan += [(40.0, -150.0, 0.0)] * 150  # onto the plate
    plan += [tuple(rng.normal(0.0, 150.0, 3)) for _ in range(300)]
    plan += [(np.nan, -50.0, np.inf), (1e308, 1e308, -1e308), (0.0, 400.0, -np.inf)] * 20
    out = np.empty(3)
    with np.errstate(over="raise", invalid="raise"):  # as the command line runs it
        for v in plan:
            a.step(list(v))
            b.advance(np.array(v, dtype=float))  # numpy scalars, as well as floats
            assert np.array_equal(b.position, a.position)
            a.step(np.array(v))
            b.advance([float(x) for x in v])  # and the session's plain floats
            got = b.read_position(out)
            assert got is out
            assert np.array_equal(a.position, got) and np.array_equal(a.position, b.position)
            assert a.contact_force == b.contact_force
    assert a.events == b.events
    assert a.events.collisions >= 1 and a.events.holes_inserted == (0,)

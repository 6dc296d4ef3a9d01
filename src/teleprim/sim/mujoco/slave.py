"""A MuJoCo-simulated 3-DOF slave carrying a peg over the rig's plate.

The slave of Sec. 4.1 of the paper is a 3-DOF PHANToM Premium whose end effector is driven
into the four holes of an aluminium plate. Here it is a Cartesian robot: three slide joints
in series along the world axes, the last carrying a capsule peg whose lowest point is the
"tip" (the reported position). Each joint has a MuJoCo ``<velocity>`` actuator (a
proportional velocity servo) with a force limit, so a commanded velocity is tracked in free
space while the plate stops the peg: the servo cannot push harder than ``force_limit``.

Frames and units
----------------
Model units are the rig's (mm); MuJoCo runs in metres and the conversion happens at the
API boundary only. The world frame of the MuJoCo model *is* the rig's frame in metres, with
the axes relabelled: world x = ``rig.plane_axes[0]``, world y = ``rig.plane_axes[1]``,
world z = ``rig.insert_axis`` (so insertion goes toward negative z). The relabelling may
flip handedness; that is harmless because the model has no gravity and is symmetric.

Gravity is off: a real PHANToM compensates its own weight, so the peg does not sag.

The plate
---------
MuJoCo has no boolean geometry, so the plate is a union of boxes (see
:func:`plate_boxes`): a bottom slab whose top is the hole bottoms (``hole_depth`` below the
surface); above it, a layer of boxes tiling the plate except for a square opening around
each hole; and inside each square opening ``N_WALL_SIDES`` wall boxes whose inner faces
form a regular polygon with *inscribed* radius ``hole_radius``. The bore is therefore a
polygon that contains the round hole: the peg axis may move ``hole_radius - peg_radius``
from the centre toward a face (exactly the rig's clearance) and up to
``hole_radius / cos(pi / N_WALL_SIDES) - peg_radius`` toward a corner (the corners lie 2 %
outside the circle for 16 sides; 0.12 mm for a 6 mm hole).
The rig gives no plate outline; the simulated plate spans the holes' bounding box plus
``PLATE_MARGIN`` on every side.

Contacts use a stiff ``solref`` (time constant ``max(2 ms, 2 dt)``, at 1 kHz the smallest
MuJoCo accepts; critically damped) and a ``solimp`` with impedance 0.95..0.99 over 1 mm, so
the soft-contact penetration at rest under the full actuator force is ~0.003 mm (MuJoCo's
defaults give millimetres) and a peg landing at 300 mm/s overshoots the surface by ~0.35 mm.
The plate layers are as thick as the hole is deep, far thicker than a step at the velocity
limit (0.3 mm at 300 mm/s, 1 kHz), so nothing tunnels through. Friction is ``FRICTION``.

The servo controls velocity, not position: a DOF commanded to stand still resists a lateral
contact force only through its velocity gain, so a peg landing on a hole's edge is pushed
sideways (and may slide into the hole), as a compliant real slave would be.

The model has one sensor, ``contacts`` (MuJoCo's contact sensor on the peg, ``data="found"``:
the number of contacts, ``data.ncon`` here since only peg-plate pairs collide); it changes no
physics, and tells the compiled session cycles (:meth:`MujocoSlave.run_cycles`) that a step
needs the contact bookkeeping, which stays in Python.

Speed: ``mj_step`` is the floor of a step (the session's commands replayed through it: 8-9 us
on the shared 2-core machine at a load of ~15, about 3-5 us idle); :meth:`MujocoSlave.advance`,
the session's path, adds a few plain-float operations to it (``bench/simulation.py``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from teleprim.errors import TeleprimError
from teleprim.sharing.roles import SlaveEvents
from teleprim.task.rig import Rig

#: Sides of the polygon approximating each round hole (inscribed radius = hole radius).
N_WALL_SIDES = 16
#: Plate extent beyond the holes' square openings, in model units (mm).
PLATE_MARGIN = 40.0
#: Thickness of the slab under the hole bottoms, in model units (mm).
BOTTOM_THICKNESS = 10.0
#: Mass of each of the three moving bodies (two carriages and the peg), kg.
BODY_MASS = 0.05
#: Servo gain in units of moved mass / dt: kv = SERVO_GAIN * mass / dt. The integrator is
#: implicit in the actuator's velocity term, so in free space the velocity error shrinks by
#: 1 / (1 + SERVO_GAIN) per step (halves every 1 ms for 1) without overshoot.
SERVO_GAIN = 1.0
#: Peg-plate friction coefficient (sliding), roughly steel on aluminium.
FRICTION = 0.3

_MM = 1e-3  # metres per model unit
_WORLD_AXES = ("1 0 0", "0 1 0", "0 0 1")


def _square_half(rig: Rig) -> float:
    """Half-side of the square opening cut around each hole for its wall boxes."""
    return 1.5 * rig.hole_radius


def _wall_reach(rig: Rig) -> float:
    """Farthest planar distance from a hole centre that its wall boxes reach."""
    outer = _square_half(rig) * math.sqrt(2.0)
    return outer / math.cos(math.pi / N_WALL_SIDES)


def _check_spacing(rig: Rig) -> None:
    # Square openings must be disjoint for the tiling, and one hole's wall boxes must stay
    # out of its neighbours' bores.
    s = _square_half(rig)
    need = _wall_reach(rig) + rig.hole_radius / math.cos(math.pi / N_WALL_SIDES)
    H = rig.holes
    for i in range(H.shape[0]):
        for j in range(i + 1, H.shape[0]):
            d = H[j] - H[i]
            if np.max(np.abs(d)) < 2 * s or np.hypot(*d) < need:
                raise TeleprimError(
                    f"slave: holes {i} and {j} are {np.hypot(*d):g} {rig.units} apart; the "
                    f"simulated plate needs at least {max(need, 2 * s * math.sqrt(2)):.3g}"
                )


def plate_boxes(rig: Rig) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The boxes whose union is the plate, in model units and world axes.

    Parameters
    ----------
    rig : Rig

    Returns
    -------
    list of (centre, half_size, yaw)
        ``centre`` and ``half_size`` are arrays of shape (3,) in world axes (plane a, plane
        b, insert), ``yaw`` the rotation about the insert axis in radians.

    Raises
    ------
    TeleprimError
        If holes are too close together for this construction.
    """
    _check_spacing(rig)
    h, depth, R = rig.plate_height, rig.hole_depth, rig.hole_radius
    s = _square_half(rig)
    H = rig.holes
    lo = H.min(axis=0) - s - PLATE_MARGIN
    hi = H.max(axis=0) + s + PLATE_MARGIN
    boxes: list[tuple[np.ndarray, np.ndarray, float]] = []

    def add(a0: float, a1: float, b0: float, b1: float, z0: float, z1: float) -> None:
        c = np.array([(a0 + a1) / 2, (b0 + b1) / 2, (z0 + z1) / 2])
        boxes.append((c, np.array([(a1 - a0) / 2, (b1 - b0) / 2, (z1 - z0) / 2]), 0.0))

    add(lo[0], hi[0], lo[1], hi[1], h - depth - BOTTOM_THICKNESS, h - depth)

    # Top layer: cut the plane into a grid at the openings' edges; per grid row, merge runs
    # of cells outside every opening into one box.
    a_cuts = np.unique(np.concatenate([[lo[0], hi[0]], H[:, 0] - s, H[:, 0] + s]))
    b_cuts = np.unique(np.concatenate([[lo[1], hi[1]], H[:, 1] - s, H[:, 1] + s]))
    for b0, b1 in itertools.pairwise(b_cuts):
        run_start = None
        for k, (a0, a1) in enumerate(itertools.pairwise(a_cuts)):
            mid = np.array([(a0 + a1) / 2, (b0 + b1) / 2])
            in_opening = bool(np.any(np.all(np.abs(H - mid) < s, axis=1)))
            if not in_opening and run_start is None:
                run_start = a0
            if in_opening and run_start is not None:
                add(run_start, a0, b0, b1, h - depth, h)
                run_start = None
            if k == len(a_cuts) - 2 and run_start is not None:
                add(run_start, a1, b0, b1, h - depth, h)

    # Bore walls: box k's inner face is tangent to the hole circle at angle theta_k. A point
    # of the square outside the polygon lies in the angular sector of its nearest face, so
    # a box reaching radially to the square's corner (s * sqrt 2) and tangentially to
    # that radius * tan(pi / N) covers it; boxes only ever lie outside the polygon.
    outer = s * math.sqrt(2.0)
    half_w = outer * math.tan(math.pi / N_WALL_SIDES)
    for ca, cb in H:
        for k in range(N_WALL_SIDES):
            th = 2 * math.pi * k / N_WALL_SIDES
            r = (R + outer) / 2
            c = np.array([ca + r * math.cos(th), cb + r * math.sin(th), h - depth / 2])
            boxes.append((c, np.array([(outer - R) / 2, half_w, depth / 2]), th))
    return boxes


def _model_xml(
    rig: Rig,
    dof_names: Sequence[str],
    dt: float,
    force_limit: float,
    vmax: np.ndarray,
    peg_length: float,
) -> str:
    world_axis = {rig.plane_axes[0]: 0, rig.plane_axes[1]: 1, rig.insert_axis: 2}
    timeconst = max(0.002, 2 * dt)  # MuJoCo clamps anything below 2 dt anyway
    solref = f"{timeconst:g} 1"
    solimp = "0.95 0.99 0.001"
    geoms = []
    for i, (c, half, yaw) in enumerate(plate_boxes(rig)):
        pos = " ".join(f"{v * _MM:.9g}" for v in c)
        size = " ".join(f"{v * _MM:.9g}" for v in half)
        geoms.append(
            f'<geom name="plate{i}" type="box" pos="{pos}" size="{size}" euler="0 0 {yaw:.12g}"'
            ' class="plate"/>'
        )
    r = rig.peg_radius * _MM
    L = peg_length * _MM
    # Chain of bodies in dof_names order, so qpos/qvel/ctrl line up with dof_names.
    bodies_open, bodies_close, actuators = [], [], []
    for i, name in enumerate(dof_names):
        axis = _WORLD_AXES[world_axis[name]]
        mass_moved = BODY_MASS * (len(dof_names) - i)  # this joint moves the rest of the chain
        kv = SERVO_GAIN * mass_moved / dt
        bodies_open.append(
            f'<body name="carriage_{i}"><inertial pos="0 0 0" mass="{BODY_MASS}"'
            f' diaginertia="1e-5 1e-5 1e-5"/>'
            f'<joint name="dof_{i}" type="slide" axis="{axis}" damping="0"/>'
        )
        bodies_close.append("</body>")
        v = vmax[i] * _MM
        actuators.append(
            f'<velocity name="servo_{i}" joint="dof_{i}" kv="{kv:.9g}" ctrllimited="true"'
            f' ctrlrange="{-v:.9g} {v:.9g}" forcelimited="true"'
            f' forcerange="{-force_limit:.9g} {force_limit:.9g}"/>'
        )
    peg = (
        f'<geom name="peg" type="capsule" fromto="0 0 {r:.9g} 0 0 {L - r:.9g}"'
        f' size="{r:.9g}" class="peg"/>'
    )
    return f"""
<mujoco model="teleprim_slave">
  <compiler angle="radian"/>
  <option timestep="{dt:.9g}" gravity="0 0 0" integrator="implicitfast"/>
  <default>
    <geom solref="{solref}" solimp="{solimp}" friction="{FRICTION} 0.005 0.0001" margin="0"/>
    <default class="plate"><geom contype="1" conaffinity="2"/></default>
    <default class="peg"><geom contype="2" conaffinity="1" mass="0"/></default>
  </default>
  <worldbody>
    {"".join(geoms)}
    {"".join(bodies_open)}{peg}{"".join(bodies_close)}
  </worldbody>
  <actuator>{"".join(actuators)}</actuator>
  <sensor><contact name="contacts" geom1="peg" data="found" num="1"/></sensor>
</mujoco>
"""


class MujocoSlave:
    """3-DOF Cartesian slave (three slide joints) carrying a cylindrical peg over the rig's
    plate; velocity-commanded at 1 kHz.

    The peg is a capsule of the rig's ``peg_radius`` and total length ``peg_length``
    (rounded ends included); its lowest point is the tip, the reported position. Each DOF
    is a slide joint along a world axis driven by a velocity servo
    (``force = kv * (v_cmd - v)``, ``kv = mass / dt``) limited to ``force_limit``; commands
    are clipped to ``velocity_limit``. Gravity is off (a real PHANToM compensates it).
    See the module docstring for frames, units and the plate's construction.

    Parameters
    ----------
    rig : Rig
    dof_names : sequence of 3 str
        The rig's three axis names in the order used by positions and velocities.
    start : array, shape (3,)
        Initial tip position, model units, order ``dof_names``.
    dt : float
        Physics time step (s).
    velocity_limit : float or sequence of 3 float
        Largest commanded speed per DOF (model units/s).
    force_limit : float
        Largest force per actuator (N).
    peg_length : float
        Peg length including its rounded ends (model units).
    insert_depth : float
        Depth of the tip below the surface, within a bore, that counts as an insertion
        (model units).
    episode_gap : float
        Longest loss of contact (s) that still continues a collision episode; 0 counts every
        rising edge of the contact flag.

    Raises
    ------
    TeleprimError
        On bad arguments, or holes too close together to build the plate.
    """

    def __init__(
        self,
        rig: Rig,
        dof_names: Sequence[str],
        start: ArrayLike,
        dt: float = 1e-3,
        velocity_limit: float | Sequence[float] = 300.0,
        force_limit: float = 20.0,
        peg_length: float = 40.0,
        insert_depth: float = 5.0,
        episode_gap: float = 0.01,
    ) -> None:
        names = [str(n) for n in dof_names] if not isinstance(dof_names, str) else [dof_names]
        axes = [*rig.plane_axes, rig.insert_axis]
        if len(names) != 3 or sorted(names) != sorted(axes):
            raise TeleprimError(
                f"slave: dof_names {names} must be the rig's 3 axes {', '.join(axes)} in some order"
            )
        for label, v in (("dt", dt), ("force_limit", force_limit), ("peg_length", peg_length)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TeleprimError(f"slave: {label} must be a positive number, got {v!r}")
        if dt > 0.01:
            raise TeleprimError(f"slave: dt {dt:g} s is too coarse for stiff contacts (<= 0.01)")
        if peg_length <= 2 * rig.peg_radius:
            raise TeleprimError(
                f"slave: peg_length {peg_length:g} must exceed the peg's diameter "
                f"{2 * rig.peg_radius:g}"
            )
        if not (math.isfinite(insert_depth) and 0 <= insert_depth <= rig.hole_depth):
            raise TeleprimError(
                f"slave: insert_depth must be in [0, hole_depth {rig.hole_depth:g}], "
                f"got {insert_depth!r}"
            )
        if not (math.isfinite(episode_gap) and episode_gap >= 0):
            raise TeleprimError(f"slave: episode_gap must be >= 0 s, got {episode_gap!r}")
        try:
            vmax = np.array(np.broadcast_to(np.asarray(velocity_limit, dtype=float), (3,)))
        except (TypeError, ValueError):
            vmax = np.full(3, np.nan)
        if not np.all(np.isfinite(vmax) & (vmax > 0)):
            raise TeleprimError(
                "slave: velocity_limit must be a positive number or 3 of them, "
                f"got {velocity_limit!r}"
            )

        self.rig = rig
        self.dof_names: tuple[str, ...] = tuple(names)
        self.velocity_limit = vmax
        self.force_limit = float(force_limit)
        self.peg_length = float(peg_length)
        self.insert_depth = float(insert_depth)
        self.episode_gap = float(episode_gap)
        self._gap_steps = round(episode_gap / dt)
        self.model = mujoco.MjModel.from_xml_string(
            _model_xml(rig, names, float(dt), float(force_limit), vmax, float(peg_length))
        )
        self.data = mujoco.MjData(self.model)
        # The bindings build a new array object on every attribute access; these views of
        # MjData's buffers stay valid for its lifetime (mj_resetData does not reallocate).
        self._qpos, self._ctrl = self.data.qpos, self.data.ctrl
        self._iins = names.index(rig.insert_axis)
        self._iplane = [names.index(a) for a in rig.plane_axes]
        # Hole centres in metres as plain floats: a Python loop over a few holes is faster
        # per step than numpy's call overhead.
        self._holes_m = [(float(a) * _MM, float(b) * _MM) for a, b in rig.holes]
        self._surface_m = rig.plate_height * _MM
        self._deep_m = (rig.plate_height - insert_depth) * _MM
        self._bore_m2 = (rig.hole_radius * _MM) ** 2
        self._f6 = np.zeros(6)
        self._sim_args: tuple | None = None  # run_cycles' fixed arguments
        self.reset(start)

    # --- state ----------------------------------------------------------------------------

    def _as_vector(self, x: ArrayLike, what: str) -> np.ndarray:
        try:
            v = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            raise TeleprimError(f"slave: {what} must be numbers") from None
        if v.shape != (3,):
            raise TeleprimError(
                f"slave: {what} must have 3 values (order {', '.join(self.dof_names)}), "
                f"got shape {v.shape}"
            )
        return v

    def reset(self, position: ArrayLike) -> None:
        """Put the peg tip at ``position`` (model units, order ``dof_names``) at rest, set the
        clock to 0 and clear the events.

        Raises
        ------
        TeleprimError
            If ``position`` does not hold 3 finite numbers.
        """
        p = self._as_vector(position, "position")
        if not np.all(np.isfinite(p)):
            raise TeleprimError("slave: position holds non-finite values")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = p * _MM
        mujoco.mj_forward(self.model, self.data)
        self._inserted: list[int] = []
        self._insert_times: list[float] = []
        self._collisions = 0
        self._contact_steps = 0
        self._max_force = 0.0
        self._n_steps = 0
        # Step of the last contact; far in the past, so a peg that starts in contact counts
        # as an episode at the first step.
        self._last_contact = -(10**18)
        self._force = self._measure_force() if self.data.ncon else 0.0

    def step(self, velocity: ArrayLike, dt: float | None = None) -> None:
        """Advance the physics by one ``dt`` with the commanded velocity (the
        :class:`~teleprim.sharing.roles.Slave` protocol).

        Parameters
        ----------
        velocity : array, shape (3,)
            Commanded tip velocity, model units/s, order ``dof_names``. Each value is
            clipped to the velocity limit (by the actuators' ``ctrlrange``); non-finite values
            command 0.
        dt : float, optional
            The control period; the physics runs at the period it was built with, so any
            other is refused.

        Raises
        ------
        TeleprimError
            If ``velocity`` does not hold 3 numbers, or ``dt`` is not the slave's period.
        """
        if dt is not None and dt != self.model.opt.timestep:
            raise TeleprimError(f"slave: dt {dt!r} s differs from the slave's period {self.dt:g} s")
        self.advance(self._as_vector(velocity, "velocity").tolist())

    def advance(self, velocity: Sequence[float]) -> None:
        """:meth:`step` without the argument check, for a loop that hands in 3 floats every
        cycle (the simulated session); the same physics and bookkeeping.

        Parameters
        ----------
        velocity : sequence of 3 float
            Commanded tip velocity, model units/s, order ``dof_names``; non-finite values
            command 0.
        """
        # Plain floats: on arrays of 3, each numpy call costs more than the arithmetic.
        v0, v1, v2 = velocity
        isfinite = math.isfinite  # per value: a sum could overflow (and numpy scalars warn)
        if not (isfinite(v0) and isfinite(v1) and isfinite(v2)):
            v0, v1, v2 = (v if isfinite(v) else 0.0 for v in (v0, v1, v2))
        ctrl = self._ctrl
        ctrl[0], ctrl[1], ctrl[2] = v0 * _MM, v1 * _MM, v2 * _MM
        mujoco.mj_step(self.model, self.data)
        self._n_steps += 1
        self._after_step()

    def _after_step(self) -> None:
        """The bookkeeping of a step just taken (``_n_steps`` counts it): contacts, the
        contact force, insertions."""
        # data.contact now holds the contacts found at the start of this step, whose forces
        # acted over it.
        # contype/conaffinity let only peg-plate pairs collide: any contact is one of those.
        data = self.data
        if data.ncon:
            force = self._measure_force()
            self._contact_steps += 1
            if self._n_steps - self._last_contact > self._gap_steps + 1:
                self._collisions += 1
            self._last_contact = self._n_steps
            self._max_force = max(self._max_force, force)
            self._force = force
        else:
            self._force = 0.0
        if self._qpos[self._iins] <= self._deep_m:  # cheap test first: most steps are above
            self._check_insertion(self._qpos)

    def ready_for_cycles(self, dt: float) -> bool:
        """Whether :meth:`run_cycles` would run cycles of ``dt`` now: not while the last step's
        contact force is not zero (contacts are the Python loop's), only at the model's step."""
        return self._force == 0.0 and dt == self.model.opt.timestep

    def run_cycles(self, i0: int, i1: int, dt: float, op: tuple, ag: tuple, ck: tuple, merge: tuple,
                   log: tuple, resume: bool = False) -> tuple[int, int]:
        """Run session cycles ``i0 ..`` (at most to ``i1``) in one compiled call
        (:func:`teleprim.sim.mujoco.cycles.run_cycles`, whose docstring gives the arguments),
        the steps' bookkeeping included; the fast path of
        :func:`teleprim.sharing.loop.run_loop` (:class:`~teleprim.sharing.roles.CompiledSlave`).

        Runs nothing (returns ``(i0, STOP_BEFORE)``) while the last step's contact force is not
        zero: contacts are the Python loop's. ``resume``: cycle ``i0`` is the one the last call
        left at ``REESTIMATE``, its clock re-estimated (its step finished) since. ``ck``: the
        agent's clock, ``(estimated, own, update)``, one of the first two None (the kernel's
        ``ck``, ``own`` and ``fu``: the phase filter's updates the kernel makes itself, or None;
        all None without an agent). ``op``: the operator's, ``(replay, reactive)``, one of
        them None (the kernel's ``op`` and ``rop``).

        Returns
        -------
        i : int
            The next cycle.
        why : int
            Why it stopped (:data:`teleprim.sim.mujoco.cycles.STOP_BEFORE`, ...).
        """
        from teleprim.sim.mujoco.cycles import AFTER_STEP, STOP_BEFORE, run_cycles

        if not resume and not self.ready_for_cycles(dt):
            return i0, STOP_BEFORE
        sim = self._sim_args
        if sim is None:
            adr = int(self.model.sensor("contacts").adr[0])
            sim = self._sim_args = (
                self.model._address, self.data._address, self._qpos, self._ctrl,
                self.data.sensordata[adr:adr + 1], self._iins, np.array(self._iplane, dtype=np.int64),
                self._deep_m, np.array(self._holes_m, dtype=float).reshape(-1, 2), self._bore_m2)
        inserted = np.zeros(len(self._holes_m), dtype=bool)
        inserted[self._inserted] = True
        estimated, own, update = ck  # the agent's clock: one of the first two (the other None)
        replay, reactive = op  # the operator's: one of the two (the other None)
        i, why = run_cycles(i0, i1, dt, bool(resume), (*sim, inserted), replay, reactive, ag, estimated, own, update,
                            merge, log)
        self._n_steps += i - i0
        if why == AFTER_STEP:
            self._after_step()
        return int(i), int(why)

    def _measure_force(self) -> float:
        """Norm of the summed peg-plate contact forces (world frame), N.

        Every contact is peg-plate (see ``contype``/``conaffinity`` in the model).
        """
        model, data, f6 = self.model, self.data, self._f6
        if data.ncon == 1:
            # The contact frame is orthonormal: the norm is the same in either frame.
            mujoco.mj_contactForce(model, data, 0, f6)
            return math.sqrt(f6[0] * f6[0] + f6[1] * f6[1] + f6[2] * f6[2])
        n = data.ncon
        F = np.empty((n, 3))
        for i in range(n):
            mujoco.mj_contactForce(model, data, i, f6)
            F[i] = f6[:3]
        # Contact frame rows: normal, tangent 1, tangent 2 (world coordinates).
        total = np.einsum("nji,nj->i", data.contact.frame.reshape(n, 3, 3), F)
        return float(np.linalg.norm(total))

    def _check_insertion(self, q: np.ndarray) -> None:
        qa, qb = float(q[self._iplane[0]]), float(q[self._iplane[1]])
        for h, (a, b) in enumerate(self._holes_m):
            if (qa - a) ** 2 + (qb - b) ** 2 <= self._bore_m2:
                if h not in self._inserted:
                    self._inserted.append(h)
                    self._insert_times.append(float(self.data.time))
                return  # bores do not overlap (the plate construction checks the spacing)

    @property
    def position(self) -> np.ndarray:
        """Peg tip position, shape (3,), model units, order ``dof_names``."""
        return self._qpos / _MM

    def read_position(self, out: np.ndarray) -> np.ndarray:
        """Write the peg tip position (model units, order ``dof_names``) into ``out``, an
        array of float of shape (3,), and return it: :attr:`position` without allocating."""
        return np.divide(self._qpos, _MM, out=out)

    @property
    def velocity(self) -> np.ndarray:
        """Peg tip velocity, shape (3,), model units/s, order ``dof_names``."""
        return self.data.qvel / _MM

    @property
    def contact_force(self) -> float:
        """Magnitude (N) of the total peg-plate contact force during the last step."""
        return self._force

    @property
    def time(self) -> float:
        """Simulated time since the last reset (s)."""
        return float(self.data.time)

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def events(self) -> SlaveEvents:
        """A snapshot of the events since the last reset."""
        seen = set(self._inserted)
        return SlaveEvents(
            holes_inserted=tuple(self._inserted),
            missed_holes=tuple(h for h in range(self.rig.n_holes) if h not in seen),
            collisions=self._collisions,
            contact_steps=self._contact_steps,
            max_contact_force=self._max_force,
            insert_times=tuple(self._insert_times),
        )

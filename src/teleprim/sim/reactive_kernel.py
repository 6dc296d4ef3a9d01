"""The reactive operator's cycle, compiled: :meth:`teleprim.sim.operators.ReactiveOperator.command`
on arrays, for the compiled session cycles (:func:`teleprim.sim.mujoco.cycles.run_cycles`),
so that sessions with a simulated subject run there too.

:class:`~teleprim.sim.operators.ReactiveOperator` is the reference: every operation is its
own, in its order, on the same floats (Python's ``min``/``max`` as :func:`_pmin`/:func:`_pmax`,
the C library's ``hypot``, ``exp``, ``cos``, ``sin``), so a session gives the same run to
the bit either way (``tests/test_reactive_kernel.py``). Its state travels in three arrays
that :meth:`~teleprim.sim.operators.ReactiveOperator.compiled_state` builds and
:meth:`~teleprim.sim.operators.ReactiveOperator.take_compiled_state` takes back:

- ``st`` (float, :data:`N_STATE`): the fields named by the ``S_*`` indices below;
- ``seen`` (float, shape (delay cycles, 3)) and ``felt`` (float, haptic delay cycles): the
  rings of what it saw and felt, the oldest at ``st[S_SEEN_HEAD]``, ``st[S_FELT_HEAD]``;
- ``events`` (int, shape (2, n_holes + 1)): the holes it inserted (row 0) and gave up (row 1)
  during the compiled cycles, ``st[S_N_INSERTED]``, ``st[S_N_MISSED]`` of each;

and its constants in ``par`` (the ``P_*`` indices), the holes in ``holes`` (shape (n, 2)), its
standard normals (the reference's block) in ``normals``.
"""

from __future__ import annotations

import math

import numpy as np

from teleprim.numerics.jit import kernel
from teleprim.sim.operators import (
    APPROACH_GAIN,
    BORE_ENTRY,
    CAREFUL_FRACTION,
    CARRY_GAIN,
    CORRECTION_GAIN,
    HEIGHT_TOLERANCE,
    MIN_CYCLE,
    MIN_DISTANCE,
    RETRACT_DEPTH,
    RETURN_TOLERANCE,
    SEARCH_TURN,
    SPEED_SMOOTHING,
)

#: The operator's states, by their code in ``st[S_STATE]``.
STATE_NAMES = ("approach", "descend", "dwell", "lift", "retract", "giveup")
APPROACH, DESCEND, DWELL, LIFT, RETRACT, GIVEUP = range(6)

# st: the operator's state.
(S_NOISE0, S_NOISE1, S_BIAS0, S_BIAS1, S_PREV0, S_PREV1, S_HAS_PREV, S_SPEED, S_AGENT_SPEED, S_AGENT_FROM,
 S_HAS_AGENT_FROM, S_HOLE, S_ATTEMPT, S_STATE, S_TIMER, S_HOLE_TIME, S_NEAR, S_CARRY, S_OFFSET0, S_OFFSET1,
 S_SEARCH_ANGLE, S_CONFIRM, S_LAST_T, S_FINISHED, S_FINISH_TIME, S_DRAWN, S_SEEN_HEAD, S_FELT_HEAD,
 S_N_INSERTED, S_N_MISSED) = range(30)
N_STATE = 30
# par: its constants for the trial.
(P_IA, P_IB, P_IY, P_CONTROLS_PLANE, P_OWN, P_AGENT, P_PLATE, P_REACH, P_TOLERANCE, P_NOISE, P_BIAS0, P_BIAS1,
 P_PARALLAX0, P_PARALLAX1, P_SPEED, P_DESCEND, P_DEPTH, P_DWELL, P_RETRIES, P_HOVER, P_SEARCH_STEP, P_LEARN_RATE,
 P_PATIENCE, P_VARIABILITY, P_REST, P_FORCE_THRESHOLD, P_JAM_FORCE, P_NOISE_TIME, P_SETTLED, P_CONFIRM,
 P_CAREFUL_HEIGHT) = range(31)
N_PAR = 31
#: Standard normals a compiled cycle may draw (two for the noise, one for a confirmation
#: time): the compiled loop leaves a cycle to Python when fewer remain in the block.
NORMALS_PER_CYCLE = 3


@kernel
def _pmin(a, b):
    """Python's ``min(a, b)``."""
    return b if b < a else a


@kernel
def _pmax(a, b):
    """Python's ``max(a, b)``."""
    return b if b > a else a


@kernel
def _normal(st, normals):
    k = int(st[S_DRAWN])
    st[S_DRAWN] = k + 1
    return normals[k]


@kernel
def _draw_confirm(st, normals, par):
    sd = 2.0 * par[P_VARIABILITY]
    if sd <= 0:
        return par[P_CONFIRM]
    return par[P_CONFIRM] * math.exp(sd * _normal(st, normals))


@kernel
def _next_hole(st, par, events, inserted):
    row, n = (0, S_N_INSERTED) if inserted else (1, S_N_MISSED)
    events[row, int(st[n])] = int(st[S_HOLE])
    st[n] += 1.0
    st[S_HOLE] += 1.0
    st[S_ATTEMPT], st[S_OFFSET0], st[S_OFFSET1] = 0.0, 0.0, 0.0
    st[S_STATE], st[S_TIMER], st[S_HOLE_TIME], st[S_NEAR] = APPROACH, 0.0, 0.0, 0.0
    st[S_CARRY] = par[P_REST]
    st[S_HAS_AGENT_FROM] = 0.0


@kernel
def _hole_lost(st, par, events, later, settled):
    """A shared mode's hole given up: the agent took the peg on to the ``later`` hole (-1:
    none) and it has settled there, or the operator's patience ran out. Whether it was."""
    if later >= 0 and settled:
        while int(st[S_HOLE]) < later:
            _next_hole(st, par, events, False)
        return True
    if st[S_HOLE_TIME] > par[P_PATIENCE]:
        _next_hole(st, par, events, False)
        return True
    return False


@kernel
def reactive_command(t, pos, force, st, seen, felt, normals, par, holes, events, v):
    """:meth:`~teleprim.sim.operators.ReactiveOperator.command` at time ``t`` with the slave at
    ``pos`` (shape (n_dofs,)) and the contact ``force``: the command into ``v`` (shape
    (n_dofs,)), the state (``st``, the rings, ``events``) updated in place."""
    ia, ib, iy = int(par[P_IA]), int(par[P_IB]), int(par[P_IY])
    own, agent = int(par[P_OWN]), int(par[P_AGENT])
    split = own >= 0
    controls_plane = par[P_CONTROLS_PLANE] != 0.0
    plate = par[P_PLATE]
    n_holes = holes.shape[0]
    for d in range(v.shape[0]):
        v[d] = 0.0
    # --- _perceive ---
    dt = _pmax(t - st[S_LAST_T], MIN_CYCLE)
    st[S_LAST_T] = t
    h = int(st[S_SEEN_HEAD])
    seen[h, 0], seen[h, 1], seen[h, 2] = pos[ia], pos[ib], pos[iy]
    h = (h + 1) % seen.shape[0]
    st[S_SEEN_HEAD] = h
    f = int(st[S_FELT_HEAD])
    felt[f] = force
    f = (f + 1) % felt.shape[0]
    st[S_FELT_HEAD] = f
    # _perceived_plane
    if par[P_NOISE] > 0:
        a = _pmin(dt / par[P_NOISE_TIME], 1.0)
        k = par[P_NOISE] * math.sqrt(2 * a)
        z0 = _normal(st, normals)
        z1 = _normal(st, normals)
        st[S_NOISE0] = st[S_NOISE0] + (-a * st[S_NOISE0] + k * z0)
        st[S_NOISE1] = st[S_NOISE1] + (-a * st[S_NOISE1] + k * z1)
    pa, pb, py = seen[h, 0], seen[h, 1], seen[h, 2]
    height = py - plate
    raw0 = pa + par[P_BIAS0] + par[P_PARALLAX0] * height + st[S_NOISE0]
    raw1 = pb + par[P_BIAS1] + par[P_PARALLAX1] * height + st[S_NOISE1]
    seen0, seen1 = raw0 - st[S_BIAS0], raw1 - st[S_BIAS1]
    y_seen = py
    if st[S_HAS_PREV] != 0.0:
        sp = np.hypot(pa - st[S_PREV0], pb - st[S_PREV1]) / dt
        st[S_SPEED] = st[S_SPEED] + _pmin(dt / SPEED_SMOOTHING, 1.0) * (sp - st[S_SPEED])
        if split:
            sa = abs((pb - st[S_PREV1]) if agent == 1 else (pa - st[S_PREV0])) / dt
            st[S_AGENT_SPEED] = st[S_AGENT_SPEED] + _pmin(dt / SPEED_SMOOTHING, 1.0) * (sa - st[S_AGENT_SPEED])
    st[S_PREV0], st[S_PREV1], st[S_HAS_PREV] = pa, pb, 1.0
    if st[S_FINISHED] != 0.0:
        return
    y_now = pos[iy]
    hole = int(st[S_HOLE])
    tg = hole if hole < n_holes else 0
    t0, t1 = holes[tg, 0], holes[tg, 1]
    e0 = t0 + st[S_OFFSET0] - seen0
    e1 = t1 + st[S_OFFSET1] - seen1
    felt_now = felt[f]
    in_bore = y_now < plate - BORE_ENTRY
    dist = np.hypot(e0, e1)
    returning = hole >= n_holes
    reach = par[P_REACH]
    vmax, vd = par[P_SPEED], par[P_DESCEND]
    # --- command ---
    st[S_HOLE_TIME] = st[S_HOLE_TIME] + dt
    state = int(st[S_STATE])
    if state == APPROACH:
        v[iy] = _pmin(_pmax(CARRY_GAIN * (st[S_CARRY] - y_seen), -vd), vd)
        believes = False
        if split:
            # _approach_mixed
            e_own = e1 if own == 1 else e0
            e_agent = e1 if agent == 1 else e0
            if abs(e_own) > MIN_DISTANCE:
                v[ib if own == 1 else ia] = math.copysign(1.0, e_own) * _pmin(vmax, APPROACH_GAIN * abs(e_own))
            near = abs(e_agent) < reach
            if near:
                st[S_NEAR] = 1.0
            tolerance = par[P_TOLERANCE] if not returning else par[P_TOLERANCE] + RETURN_TOLERANCE
            believes = near and st[S_AGENT_SPEED] < par[P_SETTLED] and abs(e_own) < tolerance
            s_agent = seen1 if agent == 1 else seen0
            if st[S_HAS_AGENT_FROM] == 0.0:
                st[S_AGENT_FROM], st[S_HAS_AGENT_FROM] = s_agent, 1.0
            if not returning:
                here = holes[hole, agent]
                moved = abs(s_agent - st[S_AGENT_FROM]) >= reach
                later = -1
                for j in range(hole + 1, n_holes):
                    if moved and abs(holes[j, agent] - s_agent) < reach and abs(holes[j, agent] - here) >= reach:
                        later = j
                        break
                if _hole_lost(st, par, events, later, st[S_AGENT_SPEED] < par[P_SETTLED]):
                    return
            elif st[S_HOLE_TIME] > par[P_PATIENCE]:
                believes, st[S_TIMER] = True, st[S_CONFIRM]
        elif controls_plane:
            if dist > MIN_DISTANCE:
                m = _pmin(vmax, APPROACH_GAIN * dist)
                v[ia], v[ib] = e0 / dist * m, e1 / dist * m
            believes = dist < (par[P_TOLERANCE] if not returning else par[P_TOLERANCE] + RETURN_TOLERANCE)
        else:
            settled = st[S_SPEED] < par[P_SETTLED]
            near = dist < reach
            if near:
                st[S_NEAR] = 1.0
            believes = near and settled
            if not returning:
                later = -1
                for j in range(hole + 1, n_holes):
                    if np.hypot(holes[j, 0] - seen0, holes[j, 1] - seen1) < reach:
                        later = j
                        break
                if _hole_lost(st, par, events, later, settled):
                    return
            elif st[S_HOLE_TIME] > par[P_PATIENCE]:
                believes, st[S_TIMER] = True, st[S_CONFIRM]
        if believes:
            st[S_TIMER] = st[S_TIMER] + dt
            if st[S_TIMER] >= st[S_CONFIRM]:
                st[S_CONFIRM] = _draw_confirm(st, normals, par)
                if returning:
                    st[S_FINISHED], st[S_FINISH_TIME] = 1.0, t
                else:
                    st[S_STATE], st[S_TIMER] = DESCEND, 0.0
        else:
            st[S_TIMER] = 0.0
    elif state == DESCEND:
        above = y_now - plate
        speed = vd if above > par[P_CAREFUL_HEIGHT] else CAREFUL_FRACTION * vd
        v[iy] = -speed
        lo, hi = -vmax, vmax
        if controls_plane and not in_bore:
            v[ia] = _pmin(_pmax(CORRECTION_GAIN * e0, lo), hi)
            v[ib] = _pmin(_pmax(CORRECTION_GAIN * e1, lo), hi)
        elif split and not in_bore:
            v[ib if own == 1 else ia] = _pmin(_pmax(CORRECTION_GAIN * (e1 if own == 1 else e0), lo), hi)
        if felt_now > par[P_FORCE_THRESHOLD] and not in_bore:
            st[S_ATTEMPT] = st[S_ATTEMPT] + 1.0
            if st[S_ATTEMPT] >= par[P_RETRIES]:
                st[S_STATE] = GIVEUP
            else:
                st[S_SEARCH_ANGLE] = st[S_SEARCH_ANGLE] + SEARCH_TURN
                if controls_plane or split:
                    sh0 = par[P_SEARCH_STEP] * math.cos(st[S_SEARCH_ANGLE])
                    sh1 = par[P_SEARCH_STEP] * math.sin(st[S_SEARCH_ANGLE])
                    if split:
                        if agent == 1:
                            sh1 = 0.0
                        else:
                            sh0 = 0.0
                    st[S_OFFSET0], st[S_OFFSET1] = st[S_OFFSET0] + sh0, st[S_OFFSET1] + sh1
                st[S_STATE], st[S_CARRY] = LIFT, plate + par[P_HOVER]
        elif in_bore and felt_now > par[P_JAM_FORCE]:
            st[S_STATE] = RETRACT if y_now < plate - RETRACT_DEPTH else GIVEUP
        elif y_now <= plate - par[P_DEPTH]:
            st[S_STATE], st[S_TIMER] = DWELL, 0.0
    elif state == DWELL:
        if st[S_TIMER] == 0.0:
            lr = par[P_LEARN_RATE]
            b0, b1 = st[S_BIAS0], st[S_BIAS1]
            st[S_BIAS0] = b0 + lr * (raw0 - t0 - b0)
            st[S_BIAS1] = b1 + lr * (raw1 - t1 - b1)
        st[S_TIMER] = st[S_TIMER] + dt
        if st[S_TIMER] >= par[P_DWELL] or felt_now > par[P_JAM_FORCE]:
            st[S_STATE] = RETRACT
    else:  # lift, retract, giveup: _rise
        v[iy] = vd
        goal = st[S_CARRY] if state == LIFT else par[P_REST]
        if y_now >= goal - HEIGHT_TOLERANCE:
            if state == LIFT:
                st[S_STATE], st[S_TIMER] = APPROACH, 0.0
            else:
                _next_hole(st, par, events, state == RETRACT)


__all__ = ["N_PAR", "N_STATE", "NORMALS_PER_CYCLE", "STATE_NAMES", "reactive_command"]

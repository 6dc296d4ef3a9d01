"""Whole control cycles in one compiled call: the replay's command, the agent's motion and
clock, Eq. 3 and MuJoCo's ``mj_step``, with the session's log rows (the simulated session's
fast path, :meth:`teleprim.sim.mujoco.slave.MujocoSlave.run_cycles`).

The kernel :func:`run_cycles` is the body of :func:`teleprim.sharing.loop.run_loop` for the
cycles where nothing but arithmetic happens: an agent-synchronized agent on Table 1's window
clock between two re-estimations, or on the default phase filter's clock, its updates
included (:func:`~teleprim.numerics.compiled_filter.filter_update`, the lead's target after
each, the lead's step and the turn gate's cap), or a human-synchronized agent on
its own clock (the learned pace, the operator's lag test and the wait), a replayed operator,
the slave in free space. It calls
MuJoCo's C ``mj_step`` directly (the library the bindings load, resolved by name), and stops

- *before* a cycle it does not handle (the operator's axes are outside the demonstrations, a
  position that is not finite, the switch to autonomy): the Python loop runs that cycle, the
  reference;
- *inside* a cycle that re-estimates Table 1's clock, after the motion and the clock's
  prediction, unless it makes the re-estimation itself (``inline``: a rhythmic clock with
  Table 1's settings, see :meth:`~teleprim.sharing.clock.ClockEstimator.between_reestimations`):
  Python makes it (``ClockEstimator._reestimate``), then the kernel goes on with that cycle's
  second half (``resume``); likewise inside a cycle whose filter update is due where the
  kernel does not make it (``fu`` None: a filter without its turn gate; or its gate's turns
  or velocity history full; ``ClockEstimator._end_updates`` makes the update and that cycle's
  lead: ``PhaseFilter.update``, ``_lead_to``), or where
  a human-synchronized agent's tracking halt begins its coupling
  (``HumanSynchronized.end_compiled``: the step's rest, ``_Agent._after_motion``), after which
  the coupled cycles are the Python loop's;
- *after* a cycle whose step needs the slave's bookkeeping (a peg-plate contact, told by the
  model's contact sensor, or the tip deep in a bore not yet inserted): the slave does it in
  Python, as :meth:`~teleprim.sim.mujoco.slave.MujocoSlave.advance` would have;
- after the operator's last cycle, or at the end of the range it was given.

Every operation is the Python loop's, in the same order, on the same floats: the same run to
the bit (``tests/test_compiled_session.py``).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os

import llvmlite.binding as llvm  # type: ignore[import-untyped]
import mujoco
import numba
import numpy as np
from numba import types

from teleprim.numerics.compiled import (
    LAG_BAND,
    LAG_PROGRESS,
    agent_step,
    all_far_at,
    operator_lags,
    progress_lags,
    remainder,
    still_progress,
    window_argmax,
)
from teleprim.numerics.compiled_filter import F_BEHIND, F_CAP, F_ELAPSED, F_RATE, F_U, filter_update
from teleprim.numerics.constants import TWO_PI
from teleprim.numerics.jit import kernel
from teleprim.sim.reactive_kernel import NORMALS_PER_CYCLE, S_DRAWN, S_FINISHED, reactive_command


def _library() -> str:
    """MuJoCo's C library, the one the bindings loaded."""
    here = os.path.dirname(mujoco.__file__)
    libs = sorted(glob.glob(os.path.join(here, "libmujoco.so*")) + glob.glob(os.path.join(here, "libmujoco*.dylib"))
                  + glob.glob(os.path.join(here, "mujoco*.dll")))
    if not libs:
        raise ImportError(f"no MuJoCo shared library next to {mujoco.__file__}")
    return libs[0]


if numba.config.DISABLE_JIT:  # type: ignore[attr-defined]  # the kernels run as Python (CI's kernels-as-Python step)
    _c_step = ctypes.CDLL(_library()).mj_step
    _c_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    _c_step.restype = None

    def mj_step(model_addr: int, data_addr: int) -> None:
        _c_step(model_addr, data_addr)
else:
    llvm.load_library_permanently(_library())
    #: ``mj_step(const mjModel*, mjData*)``, the pointers passed as integers (``_address``),
    #: resolved by name in the library the bindings loaded (so the kernel can be cached).
    mj_step = types.ExternalFunction("mj_step", types.void(types.intp, types.intp))  # type: ignore[assignment]

#: Why :func:`run_cycles` returned.
STOP_BEFORE = 0  # the next cycle is the Python loop's
RANGE_END = 1  # the range (the operator's block) is done: call again
AFTER_STEP = 2  # the last cycle's step needs the slave's bookkeeping (then the Python loop's)
OPERATOR_DONE = 3  # the last cycle was the operator's last
REESTIMATE = 4  # cycle i is half done: the clock's re-estimation (or the rest of the step) is due (then resume)


@kernel
def wrap_phase(s):
    """``np.mod(s, 2π)`` (:func:`~teleprim.numerics.compiled.remainder`), the rhythmic phase's
    ``wrap``."""
    return remainder(s, TWO_PI)


@kernel
def run_cycles(i0, i1, dt, resume, sim, op, rop, ag, ck, own, fu, merge, log):
    """Cycles ``i0 ..`` (at most to ``i1``) of the session loop, compiled.

    ``resume``: cycle ``i0`` is one this kernel left at :data:`REESTIMATE`, whose clock Python
    has re-estimated since (``ck``'s ``s``; ``own``'s), or whose step Python has finished: the
    kernel goes on with its second half.

    Parameters
    ----------
    i0, i1 : int
    dt : float
    sim : tuple
        ``(model_addr, data_addr, qpos, ctrl, found, iins, iplane, deep_m, holes_m, bore_m2,
        inserted)``: the slave's MuJoCo pointers, its ``qpos``/``ctrl``/contact-sensor views,
        the insert and plane axes, the depth that counts and the holes (metres; ``inserted`` flags).
    op : tuple or None
        ``(lo, x, v, gain, end)``: the replay's block of cycles from ``lo`` (recorded position
        and velocity, shape (B, D)), its gain and the time at which it is done (None for a
        reactive operator, ``rop``).
    rop : tuple or None
        A reactive operator's state arrays ``(st, seen, felt, normals, par, holes, events, v)``
        (:meth:`~teleprim.sim.operators.ReactiveOperator.compiled_block`; None for a replay,
        ``op``): its command each cycle is
        :func:`~teleprim.sim.reactive_kernel.reactive_command` at the cycle's position and no
        contact force (cycles with one are Python's); it stops before a cycle that might
        need more of its standard normals than the block holds, and after the cycle at which
        it finishes.
    ag : tuple or None
        The agent's state and tables (:meth:`AgentSynchronized.compiled_cycles`); None: no
        agent (human-only; then ``ck`` and ``own`` are None too).
    ck : tuple or None
        The estimated clock's (an agent-synchronized agent's; None for the human-synchronized
        one, ``own``): ``(state, dofs, mu_x, var_x, outside2, forward, period, circular,
        s_end, inline, search)`` (:meth:`~teleprim.sharing.clock.ClockEstimator.between_reestimations`);
        ``state`` = ``[s, rate, elapsed, time, halted, due, count, step_sum, last_best,
        has_last_best, behind, inline re-estimations, ...]`` is updated in place (``due``: a
        re-estimation is due, the kernel stopped at :data:`REESTIMATE`); with ``state[12]``
        set, the clock is the phase filter's, ``state[13:25]`` its fields
        (:meth:`~teleprim.sharing.clock.ClockEstimator._between_updates`; ``state[25:27]``:
        the updates made here and whether the last one knew the operator's velocity), ``due``
        what Python makes of the cycle (1: the update, 2: the lead, 3: observe's update). ``inline``: the
        kernel makes the re-estimations itself (``ClockEstimator._reestimate``'s arithmetic
        for those settings, ``search`` its window's tables and options) and goes on.
    own : tuple or None
        The human-synchronized agent's own clock (None for an estimated one, ``ck``):
        ``(state, xin, env, mean, var, lag, wait, rate, lag_step, max_wait, coupling, code,
        segments, memory)`` (:meth:`~teleprim.sharing.agents.HumanSynchronized.compiled_cycles`):
        the learned pace unless the operator lags (the lag test its ``code`` names, the wait
        and its give-up),
        held at a tracking halt; a halt with ``coupling`` stops at :data:`REESTIMATE` with
        the cycle half done (``state[5]``), Python makes the step's rest
        (``HumanSynchronized.end_compiled``); a coupled agent (``state[7]``) stops before
        the next cycle.
    fu : tuple or None
        The phase filter's updates, made here with the lead's target after each
        (:meth:`~teleprim.sharing.clock.ClockEstimator.compiled_update`: the filter's scalars,
        its belief, two buffers the beliefs alternate in, the arguments of
        :func:`~teleprim.numerics.compiled_filter.filter_update` and those of
        :func:`~teleprim.numerics.compiled.still_progress`); None: Python makes them (``ck``'s
        ``due`` 1).
    merge : tuple
        ``(g_op, g_rest, lo, hi, switch_at)``: Eq. 3's weights, the command bound and the
        switch to autonomy (inf: none).
    log : tuple
        ``(X, S, VO, VA, FF)``, the loop's records.

    Returns
    -------
    i : int
        The next cycle.
    why : int
        :data:`STOP_BEFORE`, :data:`RANGE_END`, :data:`AFTER_STEP`, :data:`OPERATOR_DONE` or
        :data:`REESTIMATE`.
    """
    model_addr, data_addr, qpos, ctrl, found, iins, iplane, deep_m, holes_m, bore_m2, inserted = sim
    # Exactly one of op and rop is None (as of ck and own below).
    if op is not None:
        op_lo, op_x, op_v, gain, op_end = op
    if rop is not None:
        r_st, r_seen, r_felt, r_normals, r_par, r_holes, r_events, r_v = rop
    D = qpos.shape[0]
    if ag is not None:
        x, v, last, follow, driven, dt_tau, frame, forcing, step, cmd, threshold = ag
    else:
        cmd = np.zeros(D)  # no agent (human-only): the Python loop's zero command, S left NaN
    g_op, g_rest, lo, hi, switch_at = merge
    X, S, VO, VA, FF = log
    vo = [0.0] * D
    # At most one of ck and own is not None (neither: no agent): numba compiles a None one's
    # branches away (each branch on the clocks below tests its own argument against None).
    s, halted = 0.0, False
    if ck is not None:
        state, dofs, mu_x, var_x, outside2, forward, period, circular, s_end, inline, search = ck
        lik, no_extra, lookback, ahead, step_s, sigma_s, min_gain, increment, corrections = search
        s, rate, elapsed, time_ = state[0], state[1], state[2], state[3]
        halted = state[4] != 0.0
        count, step_sum, last_best = int(state[6]), state[7], state[8]
        has_last, behind = state[9] != 0.0, state[10] != 0.0
        n_inline = 0
        # The phase filter's clock (state[12] set, ClockEstimator.between_reestimations): the
        # estimate (st.s), the filter's progress, rate, elapsed time, due time and cap, the
        # lead's target (and whether it is the current update's) and pace.
        filt = state[12] != 0.0
        est, f_u, f_rate, f_elapsed, f_due, f_cap = state[13], state[14], state[15], state[16], state[17], state[18]
        target, fresh, lead_rate, lead_on = state[19], state[20] != 0.0, state[21], state[22] != 0.0
        ran = False
        due_kind = 1
        n_updates = 0
        if fu is not None:
            # The phase filter's updates, made here (ClockEstimator.compiled_update): its
            # scalars, the belief (``belief``, then the two buffers in turn), its tables and
            # state, the lead's target's tables.
            (fs, buffers, belief, f_tables, f_terms, f_work, f_pu, f_box, f_gt, f_gs, f_hist, f_meta, f_vel,
             f_no_vel, f_vel_evidence, f_span, f_period, f_paces, f_grid, f_lead, f_gain, f_fastest, f_duration,
             f_floor, lead_tables) = fu
            known = False
        x_op = np.empty(dofs.shape[0])
        due = period * (1.0 - 1e-9)
    if own is not None:
        # HumanSynchronized's clock: s, halted, the wait (waited, gave up, waiting), coupled.
        (h_state, xin, env, mean, var, lag, wait, h_rate, lag_step, max_wait, coupling, lag_code, segments,
         lag_memory) = own
        s, halted = h_state[0], h_state[1] != 0.0
        waited, gave_up, waiting = h_state[2], h_state[3] != 0.0, h_state[4] != 0.0
        coupled = h_state[7] != 0.0
        half_done, h_lead = False, 0.0
    i = i0
    why = RANGE_END
    resuming = resume
    while i < i1:
        t = i * dt
        if resuming:
            # The second half of a cycle whose re-estimation Python has just made: its
            # operator's share is in VO, its command in cmd, the clock (s) the new one.
            resuming = False
            for d in range(D):
                vo[d] = VO[i, d]
        else:
            # Before the cycle: what the kernel does not handle goes to the Python loop.
            if t >= switch_at:
                why = STOP_BEFORE
                break
            if rop is not None:
                if r_normals.shape[0] - int(r_st[S_DRAWN]) < NORMALS_PER_CYCLE:
                    why = STOP_BEFORE  # the block's last normals: Python's cycle draws the next block
                    break
            if own is not None:
                if coupled:  # the coupling's state machine: the Python loop's cycles
                    why = STOP_BEFORE
                    break
            pos = X[i]
            for d in range(D):
                pos[d] = qpos[d] / 1e-3
            total = 0.0
            for d in range(D):
                total += pos[d]
            if not math.isfinite(total):
                why = STOP_BEFORE
                break
            if ck is not None:
                if all_far_at(pos, dofs, mu_x, var_x, outside2):  # ClockEstimator.is_outside
                    why = STOP_BEFORE
                    break
            # The operator's command (the replay plan's, or the reactive operator's), its bound
            # and its share (Eq. 3).
            if op is not None:
                j = i - op_lo
                for d in range(D):
                    c = op_v[j, d] + gain * (op_x[j, d] - pos[d])
                    c = lo if lo > c else c  # Python's max(c, lo), min(c, hi)
                    c = hi if hi < c else c
                    vo[d] = g_op[d] * c
                    VO[i, d] = vo[d]
            if rop is not None:
                reactive_command(t, pos, 0.0, r_st, r_seen, r_felt, r_normals, r_par, r_holes, r_events, r_v)
                for d in range(D):
                    c = r_v[d]
                    c = lo if lo > c else c
                    c = hi if hi < c else c
                    vo[d] = g_op[d] * c
                    VO[i, d] = vo[d]
            # The agent's step (_Agent.step), then its clock.
            if ag is not None:
                lead_max = agent_step(x, v, last, pos, follow, dt_tau, driven, s, frame, forcing, step, cmd)
                halted = threshold == threshold and lead_max > threshold  # NaN: no threshold
            if own is not None:
                # HumanSynchronized (_Agent._after_motion, _advance_clock): a halt with the
                # coupling is Python's (_couple), then this cycle's second half (resume).
                if halted and coupling:
                    half_done, h_lead, why = True, lead_max, REESTIMATE
                    break
                if not halted:
                    lags = False
                    if lag_code == LAG_BAND:  # operator_lags, at np.mod(s, 2π) and 10 ms on
                        sw = wrap_phase(s)
                        for d in range(D):
                            xin[0, d, 0] = sw
                            xin[1, d, 0] = sw + lag_step
                        lags = operator_lags(xin, env, mean, var, pos, follow, lag, wait)
                    elif lag_code == LAG_PROGRESS:  # at HumanSynchronized._progress
                        u = wrap_phase(s) / TWO_PI
                        if u >= 1.0:
                            u -= 1.0
                        lags = progress_lags(u, pos, follow, segments, lag_memory, wait)
                    if not lags:
                        waited, gave_up = 0.0, False
                    elif not gave_up:
                        waited += dt
                        gave_up = waited > max_wait
                    waiting = lags and not gave_up
                    if not waiting:
                        s = s + h_rate * dt  # _learned_rate: phase.advance (limit: s)
            if ck is not None:
                # The estimated clock between re-estimations (ClockEstimator._estimate).
                if filt:
                    # The phase filter's clock (ClockEstimator.update / observe, rhythmic, inside:
                    # tested above): _estimate's time, then _update_filter's advance, or observe's
                    # (halted, no lead: the filter follows, the clock holds).
                    time_ += dt
                    if halted and not lead_on:
                        f_elapsed += dt
                        if f_elapsed >= f_due:  # observe's update: Python's (PhaseFilter.update)
                            due_kind, why = 3, REESTIMATE
                            break
                    else:
                        ran = True  # st.held = False
                        c = f_u + f_rate * dt  # PhaseFilter.advance
                        f_u = f_cap if f_cap < c else c  # Python's min(c, cap)
                        f_elapsed += dt
                        est = TWO_PI * f_u  # PhaseFilter.s: phase.from_progress(u)
                        if f_elapsed >= f_due:
                            # The update (PhaseFilter.update, then ClockEstimator._end_updates:
                            # the clock's count, behind and rate; the lead's target below).
                            room = False
                            if fu is not None:
                                room = True
                                nturns, turns = f_gs[2], f_gs[1]
                                for n in range(nturns.shape[0]):
                                    if nturns[n] + 1 > turns.shape[1]:
                                        room = False  # the gate's turns are full: Python grows them
                                if f_meta[1] >= f_hist.shape[0]:
                                    room = False  # so is the velocity's history
                                if room:
                                    for n in range(dofs.shape[0]):
                                        x_op[n] = pos[dofs[n]]
                                    fs[F_U], fs[F_ELAPSED], fs[F_RATE], fs[F_CAP] = f_u, f_elapsed, f_rate, f_cap
                                    prior = belief if n_updates == 0 else buffers[(n_updates - 1) % 2]
                                    known = filter_update(prior, buffers[n_updates % 2], f_tables, f_terms, f_work,
                                                          f_pu, f_box, f_gt, f_gs, f_hist, f_meta, f_vel, f_no_vel,
                                                          fs, x_op, None, False, f_vel_evidence, f_span, f_period,
                                                          f_paces, f_grid, f_lead, f_gain, f_fastest, f_duration,
                                                          f_floor)
                                    n_updates += 1
                                    f_elapsed, f_rate, f_cap = fs[F_ELAPSED], fs[F_RATE], fs[F_CAP]
                                    count += 1
                                    behind = fs[F_BEHIND] != 0.0
                                    rate = f_rate * f_period
                                    fresh = False
                            if not room:
                                due_kind, why = 1, REESTIMATE  # Python's, then the second half (resume)
                                break
                        if not halted:
                            if not lead_on:
                                s = est
                            elif not fresh and fu is None:  # the lead's target is the last update's: Python's
                                due_kind, why = 2, REESTIMATE
                                break
                            else:
                                if not fresh:  # ClockEstimator._lead_to's target: _still_until(est)
                                    if fu is not None:
                                        target = est + TWO_PI * still_progress(wrap_phase(est) / TWO_PI, *lead_tables)
                                    fresh = True
                                # ClockEstimator._lead_to (forward = 1: rhythmic)
                                out = s + lead_rate * dt
                                if out - target > 0:
                                    out = target
                                if math.isfinite(f_cap):  # nor past the turn gate's cap
                                    cap_s = TWO_PI * f_cap
                                    if out - cap_s > 0:
                                        out = cap_s
                                if est - out > 0:
                                    out = est
                                if out - s > 0:
                                    s = out
                elif not halted:
                    time_ += dt
                    s = s + forward * rate * dt / period
                    if not circular:
                        s = min(max(s, s_end), 1.0)
                    elapsed += dt
                    if elapsed >= due:
                        elapsed = 0.0
                        if not inline:
                            # Table 1's re-estimation: Python's (ClockEstimator._reestimate), then
                            # this cycle's second half (resume).
                            why = REESTIMATE
                            break
                        # ClockEstimator._reestimate, its arithmetic in its order for these
                        # settings (rhythmic, no velocity evidence, no skip_slack, "increments" or
                        # "corrections"); the position is inside (tested above).
                        for n in range(dofs.shape[0]):
                            x_op[n] = pos[dofs[n]]
                        ib, f_best, f_zero = window_argmax(x_op, lik, s, step_s, lookback, ahead, circular, sigma_s,
                                                           no_extra)
                        units = ib - lookback
                        if units == 0 or f_best - f_zero < min_gain:
                            best = s
                        else:
                            best = s + forward * step_s * units
                        count += 1
                        behind = (best - s) * forward < 0
                        if behind:
                            step_sum += increment
                            rate = increment
                        else:
                            base = last_best if (not corrections and has_last) else s
                            step_sum += abs(best - base)
                            s = best
                            rate = step_sum / count
                        last_best, has_last = best, True
                        n_inline += 1
        for d in range(D):
            VA[i, d] = cmd[d]
        if ag is not None:
            S[i] = s
        # Eq. 3 and the slave's step (MujocoSlave.advance).
        for d in range(D):
            m = vo[d] + g_rest[d] * cmd[d]
            if not math.isfinite(m):
                m = 0.0
            ctrl[d] = m * 1e-3
        mj_step(model_addr, data_addr)
        FF[i] = 0.0
        i += 1
        if found[0] > 0:
            why = AFTER_STEP
            break
        if qpos[iins] <= deep_m:
            # Deep: a bore not yet inserted that may hold the tip (with a margin; the slave's
            # _check_insertion decides, exactly as advance would).
            qa, qb = qpos[iplane[0]], qpos[iplane[1]]
            near = False
            for h in range(holes_m.shape[0]):
                da, db = qa - holes_m[h, 0], qb - holes_m[h, 1]
                if not inserted[h] and da * da + db * db <= 1.01 * bore_m2:
                    near = True
            if near:
                why = AFTER_STEP
                break
        if op is not None:
            if t >= op_end:
                why = OPERATOR_DONE
                break
        if rop is not None:
            if r_st[S_FINISHED] != 0.0:  # ReactiveOperator.done
                why = OPERATOR_DONE
                break
    if ck is not None:
        state[0], state[1], state[2], state[3] = s, rate, elapsed, time_
        state[4] = 1.0 if halted else 0.0
        state[5] = float(due_kind) if why == REESTIMATE else 0.0
        if filt:
            state[13], state[14], state[16] = est, f_u, f_elapsed
            state[23] = 1.0 if ran else 0.0
            state[24] = dt
            if fu is not None:
                # The updates made here (ClockEstimator._end_updates takes them back).
                state[1], state[6], state[10] = rate, float(count), 1.0 if behind else 0.0
                state[15], state[18], state[19] = f_rate, f_cap, target
                state[20] = 1.0 if fresh else 0.0
                state[25], state[26] = float(n_updates), 1.0 if known else 0.0
        if n_inline > 0:
            state[1], state[6], state[7], state[8] = rate, float(count), step_sum, last_best
            state[9] = 1.0 if has_last else 0.0
            state[10] = 1.0 if behind else 0.0
            state[11] = 1.0
    if own is not None:
        h_state[0], h_state[1] = s, 1.0 if halted else 0.0
        h_state[2], h_state[3], h_state[4] = waited, 1.0 if gave_up else 0.0, 1.0 if waiting else 0.0
        h_state[5], h_state[6] = 1.0 if half_done else 0.0, h_lead
    return i, why

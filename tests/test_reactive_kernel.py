"""The reactive operator's compiled cycle (teleprim.sim.reactive_kernel.reactive_command) against
its reference, ReactiveOperator.command: the same commands and state to the bit, fed the same
positions and forces, with the state passed between them as the compiled session loop does."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import jit_disabled

from teleprim.sharing.roles import SessionContext
from teleprim.sim import reactive_kernel as rk
from teleprim.sim.operators import ReactiveOperator, Subject
from teleprim.sim.session import run_session

NAMES = ("x", "y", "z")


@pytest.fixture(scope="module")
def rhythmic(synth1, learn_model):
    """conftest's ``rhythmic``, learned with the JIT on also in CI's kernels-as-Python step."""
    return learn_model(synth1.demos[:4], kind="rhythmic")


def _state(op: ReactiveOperator) -> dict:
    """Every field of the operator's state that its commands depend on."""
    keys = ("_noise", "_bias_est", "_prev_seen", "_speed", "_agent_speed", "_agent_from", "hole", "attempt", "state",
            "timer", "hole_time", "_near", "_carry", "offset", "_search_angle", "_confirm", "_last_t", "_finished",
            "finish_time", "_drawn", "_seen_head", "_felt_head", "inserted", "missed")
    out = {k: getattr(op, k) for k in keys}
    out["_noise"] = list(out["_noise"])
    out["_seen"] = [list(r) for r in op._seen]
    out["_felt"] = list(op._felt)
    return out


def _inputs(synth1, rhythmic, mode, axes, seed):
    """The positions and contact forces of a session with a reactive subject (its run, so that
    the operator's states are all met), for both operators to be fed."""
    sub = Subject.draw(np.random.default_rng(seed))
    # (CI's kernels-as-Python step: the first hole's 4 s, the session's kernels being Python too)
    r = run_session(rhythmic, mode, synth1.rig, ReactiveOperator(synth1.rig, rhythmic.names, sub), axes, seed=seed,
                    max_time=4.0 if jit_disabled() else None)
    return sub, r.X, r.force


@pytest.mark.parametrize(("mode", "axes", "seed"), [("human-only", NAMES, 3), ("human-sync", ("y",), 4),
                                                    ("agent-sync", ("x", "y"), 5), ("agent-sync", ("y", "z"), 6)])
def test_the_compiled_cycle_is_the_operators_to_the_bit(synth1, rhythmic, mode, axes, seed):
    """Fed a session's positions and forces, the kernel's commands are the reference's, cycle by
    cycle, with the state handed over every few hundred cycles both ways (compiled_block and
    end_block, as the compiled loop does at contacts): the same commands, events and state."""
    sub, X, F = _inputs(synth1, rhythmic, mode, axes, seed)
    ctx = dict(dt=1e-3, names=NAMES, operator_axes=NAMES if mode == "human-only" else axes,
               operator_only=mode == "human-only")
    ref = ReactiveOperator(synth1.rig, rhythmic.names, sub)
    ref.reset(X[0], SessionContext(rng=np.random.default_rng(seed), **ctx))
    dut = ReactiveOperator(synth1.rig, rhythmic.names, sub)
    dut.reset(X[0], SessionContext(rng=np.random.default_rng(seed), **ctx))
    rng = np.random.default_rng(seed)
    i, n, compiled_cycles, states = 0, len(X), 0, set()
    while i < n:
        # A stretch in Python, then one compiled, of random lengths.
        for _ in range(int(rng.integers(1, 50))):
            if i >= n:
                break
            assert np.array_equal(dut.command(i * 1e-3, X[i], F[i]), ref.command(i * 1e-3, X[i], F[i]))
            states.add(ref.state)
            i += 1
        _, (replay, arrays) = dut.compiled_block(i)
        assert replay is None
        st, seen, felt, normals, par, holes, events, v = arrays
        for _ in range(int(rng.integers(1, 600))):
            if i >= n or normals.shape[0] - int(st[rk.S_DRAWN]) < rk.NORMALS_PER_CYCLE:
                break
            rk.reactive_command(i * 1e-3, X[i], float(F[i]), st, seen, felt, normals, par, holes, events, v)
            assert np.array_equal(v, ref.command(i * 1e-3, X[i], F[i])), i
            states.add(ref.state)
            compiled_cycles += 1
            i += 1
        dut.end_block()
        assert _state(dut) == _state(ref), i
    assert compiled_cycles > n / 2
    if jit_disabled():
        assert {"approach", "descend"} <= states
        return
    assert {"approach", "descend", "dwell", "retract"} <= states
    assert ref.inserted  # the run inserted holes: the events went through the kernel too


def test_a_block_must_be_ended_before_the_next(synth1, rhythmic):
    op = ReactiveOperator(synth1.rig, rhythmic.names, Subject.draw(np.random.default_rng(0)))
    op.reset(np.array([0.0, 45.0, 0.0]))
    op.compiled_block(0)
    with pytest.raises(RuntimeError, match="end_block"):
        op.compiled_block(0)
    op.end_block()
    op.compiled_block(0)


def test_an_operator_with_a_replaced_method_runs_in_the_python_loop(synth1, rhythmic):
    """A subclass or an instance that replaces a method of the cycle (a logging wrapper of
    ``command``) gets no compiled block: the kernel would not run its code."""

    class Cautious(ReactiveOperator):
        def _descend(self, v, p):
            super()._descend(v, p)
            v *= 0.5

    sub = Subject.draw(np.random.default_rng(0))
    plain = ReactiveOperator(synth1.rig, rhythmic.names, sub)
    assert plain.compiled_block is not None
    assert Cautious(synth1.rig, rhythmic.names, sub).compiled_block is None
    logged = ReactiveOperator(synth1.rig, rhythmic.names, sub)
    seen = []
    inner = logged.command
    logged.command = lambda t, x, f=0.0: seen.append(t) or inner(t, x, f)
    assert logged.compiled_block is None
    run_session(rhythmic, "human-sync", synth1.rig, logged, ("y",), max_time=2.0)
    assert len(seen) == 2000  # every cycle went through the wrapper

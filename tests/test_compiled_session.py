"""The session's compiled cycles (MujocoSlave.run_cycles, teleprim.sim.mujoco.cycles) against
the Python loop they stand for: the same run to the bit, and used where they apply."""

from __future__ import annotations

import os

import numpy as np
import pytest

import teleprim
import teleprim.sharing.loop as loop
from teleprim.data.demos import Demo
from teleprim.data.synth import synthesize
from teleprim.sim.mujoco.slave import MujocoSlave
from teleprim.sim.operators import ReactiveOperator, ReplayOperator, Subject
from teleprim.sim.session import run_session

WINDOW = {"estimator": "window", "lead": None, "start_noise": 0}  # Table 1's clock
# Table 1's clock with options whose re-estimations the kernel leaves to Python (REESTIMATE)
WINDOW_PACE = {**WINDOW, "average": "pace"}
WINDOW_VELOCITY = {**WINDOW, "velocity_evidence": True}
# The default clock (the phase filter with the lead, run_session's default) and variants: the
# filter without the lead, without the turn gate, with a tracking threshold that halts the
# agent's clock in free space (observe's updates in the kernel's stops); spread_update keeps
# the Python loop.
FILTER = None
FILTER_NO_LEAD = {"lead": None, "tracking_threshold": 0.05, "shared_halt": True}
FILTER_NO_GATE = {"filter_options": {"turn_band": None}, "tracking_threshold": 0.05, "shared_halt": True}
# The default clock with the tracking halt while shared (stops 1-24's): the halted updates
FILTER_SHARED_HALT = {"shared_halt": True}
FILTER_SPREAD = {"filter_options": {"spread_update": True}}
# The filter's accuracy options (docs/held_out_clock.md sections 6-7): the band term, the follow
# gate (the cap it sets at each update is the kernel's bound), the lagged velocity term.
FILTER_OPTIONS = {"filter_options": {"band_rate": 5.0, "band_deviation": 1.0, "turn_follow": True,
                                     "follow_reach": 2.0, "velocity_lag": 0.5}}
KEYS = ("t", "s", "X", "v_operator", "v_agent", "force", "autonomous")
# CI's kernels-as-Python step (NUMBA_DISABLE_JIT=1) runs only the short run here.
COMPILED_ONLY = pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT", "0").strip() not in ("", "0"),
                                   reason="whole sessions: too long with the kernels as Python")


@pytest.fixture(scope="module")
def data():
    return synthesize(5, seed=3)


@pytest.fixture(scope="module")
def model(data, learn_model):
    return learn_model(data.demos[:4], kind="rhythmic")


@pytest.fixture(scope="module")
def operator_demo(data, model):
    d = data.demos[4]
    t = d.t - d.t[0]
    return Demo(t=t * model.phase.duration / t[-1], X=d.X, names=d.names, source="held-out")


def _both(monkeypatch, run):
    """``run()`` through the Python loop alone, then with the compiled cycles (counted)."""
    with monkeypatch.context() as m:
        m.setattr(loop, "_compiled_cycles", lambda *a, **k: None)
        ref = run()
    calls = []
    original = MujocoSlave.run_cycles

    def counted(self, i0, *args, **kwargs):
        i, why = original(self, i0, *args, **kwargs)
        calls.append(i - i0)
        return i, why

    with monkeypatch.context() as m:
        m.setattr(MujocoSlave, "run_cycles", counted)
        got = run()
    return ref, got, calls


def _count_filter_stops(monkeypatch):
    """Counts of the filter clock's stops in the compiled cycles by what Python makes there
    (ClockEstimator._end_updates' ``state[5]``: 1 an update, 2 the lead's target, 3 observe's
    update; -1: an update while the agent's clock was halted), and ``"made"``: the updates the
    compiled cycles made themselves (``state[25]``)."""
    from collections import Counter

    from teleprim.sharing.clock import ClockEstimator

    counts: Counter = Counter()
    original = ClockEstimator._end_updates

    def counted(self, state, position):
        counts[int(state[5])] += 1
        counts["made"] += int(state[25]) if state[12] else 0
        if state[5] == 1 and state[4]:
            counts[-1] += 1
        return original(self, state, position)

    monkeypatch.setattr(ClockEstimator, "_end_updates", counted)
    return counts


def _assert_same(ref, got):
    for key in KEYS:
        a, b = np.asarray(getattr(ref, key)), np.asarray(getattr(got, key))
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), key
    assert got.events == ref.events
    assert got.metrics() == ref.metrics()


@COMPILED_ONLY
@pytest.mark.parametrize("mode,axes,operator,auto,options", [
    # tests/test_simulation.py's plain-loop cases, with Table 1's clock and with the default
    ("agent-sync", ("y",), "replay", 0.5, WINDOW), ("agent-sync", ("y",), "replay", 0.5, None),
    ("agent-sync", ("x", "y"), "reactive", None, WINDOW), ("human-sync", ("y",), "replay", None, None),
    ("human-only", ("y",), "reactive", None, None),
    # shared throughout, two operator axes, fast (contacts)
    ("agent-sync", ("y",), "replay", None, WINDOW), ("agent-sync", ("x", "y"), "replay", None, WINDOW),
    # the re-estimations in Python, the kernel stopped and resumed around each
    ("agent-sync", ("y",), "replay", None, WINDOW_PACE), ("agent-sync", ("x", "y"), "replay", 0.5, WINDOW_VELOCITY),
    # the default clock (the phase filter): its updates in Python, the kernel stopped and
    # resumed around each; variants; spread_update: the Python loop
    ("agent-sync", ("y",), "replay", None, FILTER), ("agent-sync", ("x", "y"), "replay", None, FILTER),
    ("agent-sync", ("y",), "replay", None, FILTER_SHARED_HALT),
    ("agent-sync", ("y",), "replay", None, FILTER_NO_LEAD), ("agent-sync", ("y",), "replay", 0.5, FILTER_NO_GATE),
    ("agent-sync", ("y",), "replay", None, FILTER_SPREAD), ("agent-sync", ("y",), "replay", 0.5, FILTER_OPTIONS),
    # the reactive operator's cycles compiled too (teleprim.sim.reactive_kernel), its state
    # handed over at each call; with the default clock, and the switch to autonomy
    ("human-sync", ("y",), "reactive", None, None), ("agent-sync", ("y", "z"), "reactive", 0.5, None),
    ("agent-sync", ("y",), "reactive", None, FILTER_SPREAD),
    # no agent: the operator and the slave alone
    ("human-only", ("y",), "replay", None, None),
])
def test_session_cycles_are_the_python_loop_bit_for_bit(monkeypatch, data, model, operator_demo, mode, axes,
                                                         operator, auto, options):
    def run():
        op = (ReplayOperator(operator_demo, 2.0) if operator == "replay"
              else ReactiveOperator(data.rig, model.names, Subject.draw(np.random.default_rng(4))))
        return run_session(model, mode, data.rig, op, axes, autonomous_after=auto, seed=4, max_time=6.0,
                           agent_options=options)

    dues = _count_filter_stops(monkeypatch)
    ref, got, calls = _both(monkeypatch, run)
    _assert_same(ref, got)
    compiled = sum(calls)
    if options is FILTER_SPREAD:
        assert compiled == 0  # the spread update's agent offers no compiled cycles: the Python loop
    elif operator == "reactive":
        # Nearly all the cycles where the operator drives (the Python loop's: contacts, those
        # after the switch to autonomy, the start's first cycle).
        driven = int((~ref.autonomous).sum())
        assert compiled > 0.7 * driven, (compiled, driven)
    elif mode in ("human-sync", "human-only"):
        assert compiled > 0.8 * ref.t.size  # y at 2x: its contacts are the Python loop's
    else:
        assert mode == "agent-sync" and operator == "replay"
        # The compiled cycles ran nearly all of the shared part (the re-estimations' cycles
        # too; the Python loop's are the first, contacts and the switch to autonomy)
        shared = int((~ref.autonomous).sum())
        # (a tracking threshold of 0.05 halts the clock at contacts for longer: more of them)
        assert compiled > (0.8 if options is FILTER_NO_LEAD else 0.9) * shared, dict(dues)
        # Table 1's settings: the kernel made the re-estimations (one every 20 cycles) itself,
        # and the phase filter's updates with its turn gate (the default), the lead's target
        # after them, halted or not; the others: one call per re-estimation at least, in the
        # compiled cycles (20 of them between two)
        inside = options in (WINDOW, FILTER, FILTER_SHARED_HALT, FILTER_OPTIONS)
        if inside:
            assert len(calls) < shared / 200, (len(calls), shared, dict(dues))
        elif options is not FILTER_NO_LEAD:  # (there the halted updates alone are Python's)
            assert len(calls) > compiled / 21, (len(calls), compiled)
        if options in (FILTER, FILTER_SHARED_HALT, FILTER_OPTIONS):  # their updates: the kernel's
            assert dues["made"] > shared / 25 and dues[1] == 0 and dues[2] == 0, dict(dues)
        if options is FILTER_NO_GATE:  # no gate: the updates are Python's
            assert dues[1] > shared / 25 and dues["made"] == 0
        if options is FILTER_NO_LEAD:  # observe's updates (halted, no lead): Python's
            assert dues[3] > 0 and dues["made"] > 0


@pytest.mark.slow
@COMPILED_ONLY
@pytest.mark.parametrize("clock", ["window", "default"])
@pytest.mark.parametrize("speed,axes", [(None, ("y",)), (1.0, ("y",)), (0.5, ("x", "y")), (2.0, ("y", "z"))],
                         ids=["20s-trial", "y-1x", "xy-slow", "yz-fast"])
def test_whole_sessions_are_the_python_loop(monkeypatch, speed, axes, clock):
    """bench/simulation.py's 20 s trial and the Fig. 9 cases, whole, on generator seed 0
    (y at 2x collides: contacts inside the compiled range), Table 1's clock and the default."""
    ds = synthesize(5, seed=0)
    model = teleprim.learn(ds.demos[:4], kind="rhythmic")
    op = ds.demos[4]
    pace = (op.t[-1] - op.t[0]) / 20.0 if speed is None else speed
    options = WINDOW if clock == "window" else None

    def run():
        return run_session(model, "agent-sync", ds.rig, ReplayOperator(op, pace), axes, agent_options=options)

    ref, got, calls = _both(monkeypatch, run)
    _assert_same(ref, got)
    assert sum(calls) > 0.9 * ref.t.size


def _count_human_stops(monkeypatch):
    """Counts, in the compiled cycles, of the cycles left half done (``half``: a tracking halt
    with the coupling, HumanSynchronized.end_compiled), and in the run's Python clock steps
    (the reference's: HumanSynchronized._advance_clock, _couple) of the cycles waiting, given
    up and coupled."""
    from collections import Counter

    from teleprim.sharing.agents import HumanSynchronized

    counts: Counter = Counter()
    end, advance, couple = HumanSynchronized.end_compiled, HumanSynchronized._advance_clock, HumanSynchronized._couple

    def counted_end(self, ck, position):
        counts["half"] += int(ck[1][0][5])
        return end(self, ck, position)

    def counted_advance(self, position, dt):
        advance(self, position, dt)
        counts["waiting"] += self.waiting
        counts["gave_up"] += self._gave_up

    def counted_couple(self, *args):
        couple(self, *args)
        counts["coupled"] += self.coupled

    monkeypatch.setattr(HumanSynchronized, "_couple", counted_couple)
    monkeypatch.setattr(HumanSynchronized, "end_compiled", counted_end)
    monkeypatch.setattr(HumanSynchronized, "_advance_clock", counted_advance)
    return counts


@COMPILED_ONLY
@pytest.mark.parametrize("speed,axes,options,auto,expect", [
    # the bench's row (y at 1x) and other speeds and axes: the operator lags, the clock waits
    (1.0, ("y",), None, None, "waiting"), (0.5, ("x", "y"), None, None, "gave_up"),
    (0.6, ("y", "z"), None, None, "waiting"),
    # y at 2x collides: coupled halts at the contacts (the Python loop's), then the kernel again
    (2.0, ("y",), None, None, "coupled"), (2.0, ("y",), {"coupling": False}, None, "halted"),
    # halts in free space with the coupling: the kernel leaves those cycles half done
    (1.0, ("y",), {"tracking_threshold": 0.05}, None, "half"),
    # give-ups inside the kernel, then autonomy from half-way (the Python loop's)
    (1.0, ("y",), {"wait_for_operator": 0.5, "max_wait": 0.05}, 0.25, "gave_up"),
    # no lag test; stops 11-22's band test
    (1.0, ("x",), {"wait_for_operator": None}, None, None),
    (0.5, ("x", "y"), {"lag_test": "band"}, None, "gave_up"),
], ids=["y-1x", "xy-slow", "yz-slow", "y-2x-contacts", "y-2x-no-coupling", "halts-coupled", "give-ups-autonomy",
        "no-wait", "band-test"])
def test_human_sync_cycles_are_the_python_loop(monkeypatch, data, model, operator_demo, speed, axes, options, auto,
                                               expect):
    """The human-synchronized agent's compiled cycles (HumanSynchronized.compiled_cycles: the
    learned pace, the lag test, the wait and its give-up in the kernel; a coupled halt handed
    to Python) against the Python loop, to the bit; the kernel ran most of the shared cycles."""
    def run():
        return run_session(model, "human-sync", data.rig, ReplayOperator(operator_demo, speed), axes, seed=4,
                           max_time=6.0, agent_options=options, autonomous_after=auto)

    counts = _count_human_stops(monkeypatch)
    ref, got, calls = _both(monkeypatch, run)
    _assert_same(ref, got)
    shared = int((~ref.autonomous).sum())
    assert sum(calls) > (0.55 if expect == "half" else 0.8) * shared, dict(counts)
    if expect in ("waiting", "gave_up"):
        assert counts[expect] > 0 and counts["waiting"] > 0
    if expect == "half":
        assert counts["half"] > 50
    if expect == "halted":
        assert (ref.s[1:] == ref.s[:-1]).sum() > counts["waiting"]  # the clock held, not waiting
    if expect in ("coupled", "half"):
        assert counts["coupled"] > 100
    if auto is not None:
        assert ref.autonomous.any()


def test_wrap_phase_is_numpys_mod():
    """The kernel's wrap of a rhythmic phase (cycles.wrap_phase) is np.mod(s, 2π) to the bit."""
    from teleprim.sim.mujoco.cycles import wrap_phase

    rng = np.random.default_rng(1)
    two_pi = 2 * np.pi
    values = [0.0, -0.0, two_pi, -two_pi, 2 * two_pi, np.nextafter(two_pi, 0), -np.nextafter(0, 1), 1e-300, -1e-300,
              1e17, -1e17, np.inf, -np.inf, np.nan, *rng.uniform(-50, 50, 200), *(rng.integers(-9, 9, 50) * two_pi)]
    for v in values:
        with np.errstate(invalid="ignore"):  # np.mod(±inf): NaN, as the kernel's
            a, b = np.float64(wrap_phase(float(v))), np.mod(np.float64(v), two_pi)
        assert a.tobytes() == b.tobytes(), v


def test_steady_rate_is_the_phases_advance():
    """Phase.steady_rate: the rhythmic phase's advance is s + steady_rate(tau) dt to the bit
    (the kernel's learned pace); the discrete phase has none."""
    from teleprim.dmp.phase import DiscretePhase, RhythmicPhase

    rng = np.random.default_rng(2)
    ph = RhythmicPhase(duration=16.12)
    for s, tau, dt in zip(rng.uniform(-20, 40, 100), rng.uniform(0.2, 3, 100), [1e-3, 2e-3, 5e-4] * 34, strict=False):
        rate = ph.steady_rate(float(tau))
        assert ph.limit(ph.advance(float(s), dt, float(tau))) == float(s) + rate * dt
    assert DiscretePhase(duration=2.0).steady_rate() is None


def test_contact_sensor_counts_the_contacts(data):
    """The kernel learns of a contact from the model's contact sensor: > 0 exactly when MuJoCo
    found contacts, through landings, slides along the plate and lifts."""
    names = tuple(data.demos[0].names)
    slave = MujocoSlave(data.rig, names, data.demos[0].X[0])
    ins = names.index(data.rig.insert_axis)
    adr = int(slave.model.sensor("contacts").adr[0])
    seen = 0
    for i in range(1500):
        v = [40.0 * np.sin(i / 200.0), 40.0 * np.cos(i / 170.0), 0.0]
        v[ins] = -120.0 if (i // 300) % 2 == 0 else 60.0
        slave.advance(v)
        ncon = slave.data.ncon
        assert (slave.data.sensordata[adr] > 0) == (ncon > 0)
        assert slave.data.sensordata[adr] == ncon
        seen += ncon > 0
    assert seen > 100


@pytest.mark.parametrize("mode,options", [("agent-sync", WINDOW), ("agent-sync", FILTER), ("human-sync", None),
                                          ("human-sync", {"tracking_threshold": 0.05})],
                         ids=["window", "default", "human-sync", "human-sync-halts"])
def test_compiled_cycles_kernel_on_a_short_run(monkeypatch, data, model, operator_demo, mode, options):
    """A short run (0.3 s, small enough for CI's kernels-as-Python step, where run_cycles and
    mj_step run as Python through ctypes): the compiled cycles are the Python loop's, on
    Table 1's clock, on the default (the phase filter: 15 updates) and on the human-synchronized
    agent's (with halts in free space: coupled, the cycles half done and the Python loop's)."""
    def run():
        return run_session(model, mode, data.rig, ReplayOperator(operator_demo, 1.0), ("y",), seed=4,
                           max_time=0.3, agent_options=options)

    ref, got, calls = _both(monkeypatch, run)
    _assert_same(ref, got)
    assert sum(calls) > 0.8 * ref.t.size


def test_first_departure_is_its_reference(model):
    """The lead's target kernel (compiled.first_departure) against its numpy reference, on the
    clock's own mean path and on random paths, rhythmic and not, from every kind of start."""
    from teleprim.numerics.compiled import first_departure
    from teleprim.sharing.clock import ClockEstimator, first_departure_reference

    clock = ClockEstimator(model, [model.dof_index("y")], estimator="filter", lead=0.25)
    _, path = clock._mean_path()
    band = clock._lead_band
    rng = np.random.default_rng(0)
    cases = [(path, band)] + [(np.cumsum(rng.normal(size=(d, 101)), axis=1), rng.uniform(0.5, 4.0, d))
                              for d in (1, 2, 3)]
    for p, b in cases:
        G = p.shape[1] - 1
        for i in [0, 1, G // 2, G - 1, G, *rng.integers(0, G + 1, 20)]:
            for circular in (True, False):
                n = G // 2 if circular else G + 1 - i
                assert first_departure(p, int(i), n, b, circular) == first_departure_reference(p, int(i), n, b,
                                                                                               circular)


def test_descent_bottom_is_its_reference(model):
    """The lead's descent kernel (compiled.descent_bottom, with compiled.next_bottom) against its
    numpy reference through the turn gate's next_bottom: on the clock's own mean path and gate
    from every start, and on random paths with gates of their own, rhythmic and not, at
    allowances from none to any."""
    from teleprim.numerics.compiled import descent_bottom, first_departure, next_bottom
    from teleprim.sharing.clock import ClockEstimator, descent_bottom_reference
    from teleprim.sharing.phase_filter import TurnGate

    clock = ClockEstimator(model, [model.dof_index("y")], estimator="filter", lead=0.25)
    _, path = clock._mean_path()
    rng = np.random.default_rng(1)
    cases = [(path, clock._lead_band, clock.filter.gate, True)]
    for d in (1, 2, 3):
        p = np.cumsum(rng.normal(size=(d, 201)), axis=1)
        b = rng.uniform(0.5, 2.0, d)
        for circular in (True, False):
            grid = np.arange(200) / 200 if circular else np.linspace(0.0, 1.0, 201)
            gp = p[:, :200] if circular else p
            gate = TurnGate(gp, b, grid, circular, gate_deep=bool(rng.integers(2)))
            cases.append((p, b, gate, circular))
    found = 0
    for p, b, gate, circular in cases:
        G = p.shape[1] - 1
        for u in rng.uniform(-0.2, 2.5, 50) if circular else rng.uniform(0.0, 1.0, 50):
            for d in range(p.shape[0]):
                want = gate.next_bottom(d, float(u), 0.5)
                got = next_bottom(gate.bottoms, gate.bottom_count, d, float(u), 0.5, circular)
                assert (np.isnan(got) and want is None) or got == want
        for i in [0, 1, G // 2, G - 1, *rng.integers(0, G, 30)]:
            n = G // 2 if circular else G + 1 - i
            k = first_departure(p, int(i), n, b, circular)
            if k >= n:
                continue
            u1 = i / G + max(k - 1, 0) / G + (float(rng.integers(0, 3)) if circular else 0.0)
            for allowance in (0.0, 0.5, 1.0, 3.0, np.inf):
                want = descent_bottom_reference(gate, p, int(i), int(k), u1, b, allowance, circular)
                got = descent_bottom(p, int(i), int(k), u1, b, allowance, gate.bottoms, gate.bottom_count, circular)
                assert (np.isnan(got) and want is None) or got == want, (i, k, allowance)
                found += want is not None
    assert found > 20  # the descents are there, not only the Nones

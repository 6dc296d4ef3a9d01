"""Speed of the simulated session (the 1 kHz cycle), measured as CPU time of this process.

Run: ``python bench/simulation.py [--repeats R] [--clock default|window] [--filter-options JSON]``

``--clock window``: the agent-synchronized agent on Table 1's window clock (``estimator="window",
lead=None, start_noise=0``, the paper's setting, where the session runs the compiled cycles
and the re-estimations inside them); default: the project's default clock (the phase filter,
whose cycles run compiled with its updates and the lead's targets). The human-synchronized
agent's cycles run compiled on either (its own clock, the lag test and the wait inside), and
so do the reactive subject's (``teleprim.sim.reactive_kernel``: the study's sessions) and the
human-only session's (no agent).

A model learned from 4 ``teleprim synth`` demos (seed 0, K from the rule), the fifth demo as
the operator, the rig's MuJoCo slave at 1 kHz. For each case, every number is the least CPU
time (``time.process_time``: the machine is shared, wall time measures the others' jobs) of
``R`` interleaved repeats, all in this run:

- ``run_session``: the session as the library runs it;
- ``plain loop``: the same session written plainly with the public, checked calls
  (``operator.command``, ``merge``, ``slave.step``, ``slave.position``, a row of every log
  array per cycle): the loop as it was before it was made fast; it must give the same run to
  the bit, which is checked here;
- ``mj_step``: the physics alone, ``mujoco.mj_step`` replaying the session's own commands
  (the same contacts), the reference every other time is divided by;
- ``agent``: the agent alone, a fresh agent stepped through the session's own positions
  (the same calls the session makes), with warm caches;
- ``no agent``: ``run_session`` with the agent replaced by a stand-in that returns the run's
  recorded commands: the loop's own cost (the cycle minus it is what the agent costs in the
  loop, where MuJoCo and the loop evict its caches);
- the agent-synchronized step split into its clock update and forcing terms, each alone.

``x real time`` is simulated time over CPU time; ``/ mj_step`` is a cycle's CPU time over
the physics' alone, which the machine's load changes much less.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.learning.reproduce import ForcingField
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized, merge
from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.loop import MODES
from teleprim.sharing.roles import SessionContext
from teleprim.sim.mujoco.slave import MujocoSlave
from teleprim.sim.operators import ReactiveOperator, ReplayOperator, Subject
from teleprim.sim.session import TRACKING_THRESHOLD, VELOCITY_LIMIT, run_session

OPTS = {"velocity_limit": VELOCITY_LIMIT, "tracking_threshold": TRACKING_THRESHOLD}
#: The agent-synchronized clock's options (``--clock``).
CLOCK: dict = {}
WINDOW = {"estimator": "window", "lead": None, "start_noise": 0}


def make_agent(model, mode, axes, rig=None):
    """The session's agent (agent-sync: given the rig's bores, as run_session does)."""
    if mode == "agent-sync":
        return AgentSynchronized(model, list(axes), **OPTS, **CLOCK, bores=rig)
    if mode == "human-sync":
        return HumanSynchronized(model, list(axes), **OPTS)
    return None


def plain_loop(model, mode, rig, operator, axes, seed=0, dt=1e-3):
    """run_session's loop as it was: public checked calls, every log row written per cycle."""
    names, D = tuple(model.names), len(model.names)
    duration = getattr(operator, "duration", None)
    span = duration if duration is not None else model.phase.duration
    max_time = 3.0 * max(span, model.phase.duration) + 5.0
    x0 = operator.start if getattr(operator, "start", None) is not None else np.array(model.start, float)
    slave = MujocoSlave(rig, names, x0, dt=dt, velocity_limit=1.2 * VELOCITY_LIMIT)
    operator_only = MODES[mode].operator_only
    gamma = np.ones(D) if operator_only else np.isin(names, axes).astype(float)
    agent = make_agent(model, mode, axes, rig)
    rng = np.random.default_rng(seed)
    operator.reset(x0, SessionContext(dt=dt, rng=rng, names=names, operator_axes=names if operator_only else axes,
                                      operator_only=operator_only))
    if agent is not None:
        agent.reset(x0)
    n_max = int(np.ceil(max_time / dt))
    T, S, FF = np.empty(n_max), np.full(n_max, np.nan), np.empty(n_max)
    X, VO, VA = np.empty((n_max, D)), np.zeros((n_max, D)), np.zeros((n_max, D))
    n = 0
    for i in range(n_max):
        t = i * dt
        pos, force = slave.position, slave.contact_force
        v_op = np.minimum(np.maximum(operator.command(t, pos, force), -VELOCITY_LIMIT), VELOCITY_LIMIT)
        v_ag = agent.step(pos, dt) if agent is not None else np.zeros(D)
        slave.step(merge(gamma, v_op, v_ag, validate=False))
        T[i], X[i], VO[i], VA[i], FF[i] = t, pos, gamma * v_op, v_ag, force
        if agent is not None:
            S[i] = agent.s
        n = i + 1
        if operator.done(t):
            break
    return np.column_stack([T[:n], S[:n], X[:n], VO[:n], VA[:n], FF[:n]])


def physics_alone(model, rig, r, dt=1e-3) -> float:
    """CPU time of mj_step replaying the session's commands; checks it retraces the run."""
    slave = MujocoSlave(rig, tuple(model.names), r.X[0], dt=dt, velocity_limit=1.2 * VELOCITY_LIMIT)
    gamma = np.isin(model.names, r.settings["operator_axes"]).astype(float)
    ctrl = np.ascontiguousarray((r.v_operator + (1.0 - gamma) * r.v_agent) * 1e-3)
    m, d = slave.model, slave.data
    qpos = np.empty_like(r.X)
    c0 = time.process_time()
    for i in range(ctrl.shape[0]):
        d.ctrl[:] = ctrl[i]
        mujoco.mj_step(m, d)
        qpos[i] = d.qpos
    cpu = time.process_time() - c0
    err = float(np.abs(qpos[:-1] * 1e3 - r.X[1:]).max()) if len(r.X) > 1 else 0.0
    assert err < 1e-9, f"the replayed physics left the run by {err} mm"
    return cpu


def agent_alone(model, mode, axes, r, rig, dt=1e-3) -> float:
    agent = make_agent(model, mode, axes, rig)
    if agent is None:
        return 0.0
    agent.reset(r.X[0])
    c0 = time.process_time()
    for x in r.X:
        agent.step(x, dt)
    return time.process_time() - c0


def without_agent(model, mode, rig, make, axes, r) -> float:
    """CPU time of run_session with the agent replaced by a stand-in that returns the run's
    recorded commands and clock: the loop without the agent's work (same run, checked)."""
    base = {"agent-sync": AgentSynchronized, "human-sync": HumanSynchronized}[mode]

    class Recorded(base):
        def reset(self, position):
            self._k, self.s = 0, float(r.s[0])
            return self.s

        def compiled_cycles(self, dt):
            return None  # this stand-in's step is the recording's, not the compiled cycles'

        def step(self, position, dt):
            k, self._k = self._k, self._k + 1
            self.s = float(r.s[k])
            return r.v_agent[k]

    stand_in = Recorded(model, list(axes), **OPTS, **(CLOCK if mode == "agent-sync" else {}))
    c0 = time.process_time()
    r2 = run_session(model, mode, rig, make(), axes, agent=stand_in)
    cpu = time.process_time() - c0
    assert np.array_equal(r2.X, r.X), "the stand-in agent changed the run"
    return cpu


def agent_split(model, r, dt=1e-3) -> tuple[float, float]:
    """CPU time of the agent-synchronized step's two kernels alone, through the session's
    positions: the clock (Table 1: ``ClockEstimator.update``) and the forcing terms (GMR of
    the forcing terms at the position and the clock, the bulk of the compiled motion step)."""
    clock = ClockEstimator(model, [model.dof_index("y")])
    clock.start(r.X[0])
    c0 = time.process_time()
    for x in r.X:
        clock.update(x, dt)
    t_clock = time.process_time() - c0
    field = ForcingField(model)
    s = np.mod(r.s, 2 * np.pi).tolist()
    c0 = time.process_time()
    for x, si in zip(r.X, s, strict=True):
        field(x, si)
    return t_clock, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--clock", choices=("default", "window"), default="default")
    ap.add_argument("--filter-options", type=json.loads, default=None,
                    help='the default clock\'s filter options, e.g. \'{"band_rate": 0, "turn_follow": false}\' '
                         "(stop 15's filter)")
    args = ap.parse_args()
    if args.clock == "window":
        CLOCK.update(WINDOW)
    elif args.filter_options:
        CLOCK["filter_options"] = args.filter_options
    ds = synthesize(5, seed=0)
    model = learn(ds.demos[:4], kind="rhythmic")
    op = ds.demos[4]
    duration = op.t[-1] - op.t[0]
    print(f"model: K={model.training.components}, learned cycle {model.phase.duration:.2f} s; "
          f"least CPU time of {args.repeats} repeats; agent-sync clock: {args.clock} {CLOCK or ''}")
    def subject():
        return ReactiveOperator(ds.rig, model.names, Subject.draw(np.random.default_rng(0)))

    cases = [
        ("agent-sync, y replayed, 20 s trial", "agent-sync", ("y",), lambda: ReplayOperator(op, duration / 20.0)),
        ("human-sync, y replayed at 1x", "human-sync", ("y",), lambda: ReplayOperator(op, 1.0)),
        ("human-only, reactive subject", "human-only", ("x", "y", "z"), subject),
        # the study's sessions (teleprim study): a simulated subject in each mode
        ("human-sync, reactive subject", "human-sync", ("y",), subject),
        ("agent-sync, reactive subject", "agent-sync", ("y",), subject),
    ]
    run_session(model, "agent-sync", ds.rig, ReplayOperator(op, 4.0), ("y",), agent_options=CLOCK or None)  # warm up
    header = (f"{'case':38s} {'steps':>6s} {'run_session':>12s} {'x real':>7s} {'/ mj_step':>9s} "
              f"{'plain loop':>11s} {'/ mj_step':>9s} {'speed-up':>8s} {'mj_step':>8s} {'agent':>8s} {'rest':>8s} "
              f"{'no agent':>9s}")
    print(header)
    split = None
    for k, (label, mode, axes, make) in enumerate(cases):
        best = {"new": np.inf, "old": np.inf, "phys": np.inf, "agent": np.inf, "loop": np.inf}
        for _ in range(args.repeats):
            c0 = time.process_time()
            r = run_session(model, mode, ds.rig, make(), axes, agent_options=CLOCK if mode == "agent-sync" else None)
            best["new"] = min(best["new"], time.process_time() - c0)
            c0 = time.process_time()
            old = plain_loop(model, mode, ds.rig, make(), axes)
            best["old"] = min(best["old"], time.process_time() - c0)
            best["phys"] = min(best["phys"], physics_alone(model, ds.rig, r))
            best["agent"] = min(best["agent"], agent_alone(model, mode, axes, r, ds.rig))
            if mode != "human-only":
                best["loop"] = min(best["loop"], without_agent(model, mode, ds.rig, make, axes, r))
            if k == 0:  # the agent-sync step's split, on the replay
                ck, fc = agent_split(model, r)
                split = (min(ck, split[0]), min(fc, split[1]), r.t.size, best) if split else (ck, fc, r.t.size, best)
        new = np.column_stack([r.t, r.s, r.X, r.v_operator, r.v_agent, r.force])
        assert new.tobytes() == old.tobytes(), f"{label}: run_session and the plain loop differ"
        n = r.t.size
        us = {k: v / n * 1e6 for k, v in best.items()}
        rest = us["new"] - us["phys"] - us["agent"]
        loop = f"{us['loop']:6.1f} us" if np.isfinite(us["loop"]) else f"{'—':>9s}"
        # Cycles that ran compiled (window clock) are cheaper than the Python step alone:
        # the split into agent and rest does not apply to them.
        rest_text = f"{rest:5.1f} us" if rest >= 0 else f"{'—':>8s}"
        print(f"{label:38s} {n:6d} {us['new']:9.1f} us {r.execution_time / best['new']:6.1f}x "
              f"{us['new'] / us['phys']:8.2f}x {us['old']:8.1f} us {us['old'] / us['phys']:8.2f}x "
              f"{best['old'] / best['new']:7.2f}x {us['phys']:5.1f} us {us['agent']:5.1f} us {rest_text} {loop}")
    print("per cycle: run_session = mj_step + agent (alone, warm caches) + rest (operator, merge, logging, "
          "loop, and what the agent costs more inside the loop); 'no agent': run_session with a stand-in agent "
          "replaying the run's commands. The plain loop gives the same run to the bit")
    print(f"{args.clock} clock: the agent-sync cycles between contacts run compiled (MujocoSlave.run_cycles; "
          "the default clock's filter updates inside them), and so do the human-sync ones (its own "
          "clock; a coupled halt in Python) and the human-only ones, with a replay or a reactive subject (its "
          "state handed to the kernel and back), so 'agent' (the Python step alone) and 'no agent' (a stand-in "
          "agent without compiled cycles: the Python loop) time the Python path, not that cycle; its rest is "
          "shown as —")
    ck, fc, n, best = split
    agent = best["agent"] / n * 1e6
    print(f"agent-sync step alone {agent:.1f} us = clock update {ck / n * 1e6:.1f} us + forcing terms "
          f"{fc / n * 1e6:.1f} us + the rest of the step {agent - (ck + fc) / n * 1e6:.1f} us "
          f"(Python around the compiled calls), on the Python path")


if __name__ == "__main__":
    main()

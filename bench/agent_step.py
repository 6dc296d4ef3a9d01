"""Latency of the agent-synchronized control step, start-clock inference and simulation speed.

Run: ``python bench/agent_step.py``

A model learned from 4 ``teleprim synth`` demos (seed 0, K from the rule) drives x and z while
a fifth demo's y axis is replayed, at 1 kHz, with the paper's window (N = 4000, delta = 2e-4,
Delta = 1e-3) and N2 = 1300. Printed, all measured in this run:

- ``AgentSynchronized.step`` p50/p99 over a whole replayed cycle, and p50/p99 of the steps
  that re-estimate the clock (one per 20 ms), in wall time and in the thread's CPU time
  (``time.thread_time``: on a shared machine the wall-time p99 is the others' preemption),
  against the target of 100 µs (issue 11), for
  Table 1's window (``estimator="window", lead=None``), the (progress, pace) filter
  (``estimator="filter", lead=None``) and the filter with the lead over still stretches (the
  agent-synchronized default, ``AgentSynchronized.CLOCK_DEFAULTS``), and the default with each
  filter update spread over the cycles until the next (``filter_options={"spread_update": True}``);
- the filter's read-out kernel against its numpy reference (same bits, and the ratio);
- the same window's best sample found by a naive vectorised evaluation (every sample times
  every component, numpy + scipy ``logsumexp``), and the ratio;
- the forcing-term kernel against the batched numpy reference it is tested against, one point
  per call;
- start-clock inference over N2 = 1300 phases (target 5 ms);
- a 20 s agent-synchronized MuJoCo trial as a multiple of real time, in CPU time of this
  process, and against the bare ``mujoco.mj_step`` loop replaying its commands (target 50x).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.learning.reproduce import ForcingField, forcing
from teleprim.numerics.compiled import filter_read_out as compiled_read_out
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.phase_filter import filter_read_out, marginal_and_box
from teleprim.sim.mujoco.slave import MujocoSlave
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session


def percentiles(a) -> tuple[float, float]:
    p50, p99 = np.percentile(np.asarray(a) * 1e6, [50, 99])
    return float(p50), float(p99)


def main() -> None:
    ds = synthesize(5, seed=0)
    model = learn(ds.demos[:4], kind="rhythmic")
    op = ds.demos[4]
    dt = 1e-3
    t = np.arange(0.0, op.t[-1] - op.t[0], dt)
    Y = np.interp(t, op.t - op.t[0], op.X[:, 1])
    print(f"model: K={model.training.components}, 3 DOFs; operator on y, {t.size} steps at 1 kHz")

    # --- the control step (Table 1's window; the (progress, pace) filter; the default)
    positions = []
    spread = {"filter_options": {"spread_update": True}}
    variants = (("window", {"estimator": "window", "lead": None, "start_noise": 0}),
                ("filter", {"estimator": "filter", "lead": None}),
                ("default", dict(AgentSynchronized.CLOCK_DEFAULTS)),
                ("default, spread", {**AgentSynchronized.CLOCK_DEFAULTS, **spread}))
    read_outs = []
    for name, options in variants:
        estimator = options["estimator"]
        agent = AgentSynchronized(model, ["y"], velocity_limit=250.0, **options)
        x = op.X[0].copy()
        agent.reset(x)
        agent.step(x, dt)  # compile
        timer = agent.clock.filter.state if estimator == "filter" else agent.clock.state
        period = agent.clock.filter.period if estimator == "filter" else agent.clock.period
        lat, reest, cpu, cpu_reest = [], [], [], []
        for i in range(t.size):
            elapsed = timer.elapsed if estimator == "window" else agent.clock.filter.state.elapsed
            c0 = time.thread_time()
            t0 = time.perf_counter()
            v = agent.step(x, dt)
            lat.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            if elapsed + dt >= period * (1 - 1e-9):
                reest.append(lat[-1])
                cpu_reest.append(cpu[-1])
                if estimator == "window":
                    positions.append((x.copy(), agent.clock.s))
            x = x + v * dt
            x[1] = Y[i]
            if name == "default" and i % 200 == 0:
                read_outs.append(agent.clock.filter.state.belief.copy())
        p50, p99 = percentiles(lat)
        r50, r99 = percentiles(reest)
        print(f"AgentSynchronized.step ({name}: {options})")
        print(f"  every step             p50 {p50:7.1f} us   p99 {p99:7.1f} us   (target p99 <= 100 us)")
        print(f"  steps re-estimating    p50 {r50:7.1f} us   p99 {r99:7.1f} us   ({len(reest)} of {len(lat)})")
        c50, c99 = percentiles(cpu)
        d50, d99 = percentiles(cpu_reest)
        print(f"  CPU time (thread)      p50 {c50:7.1f} us   p99 {c99:7.1f} us;   re-estimating p50 {d50:7.1f} us "
              f"  p99 {d99:7.1f} us")

    # --- the filter's read-out: the kernel against its numpy reference ---------------
    f = AgentSynchronized(model, ["y"], **AgentSynchronized.CLOCK_DEFAULTS).clock.filter
    tk, tn, same = [], [], 0
    for b in read_outs:
        t0 = time.perf_counter()
        pu, box = marginal_and_box(b, True)
        got = compiled_read_out(b, pu, box, f.paces, f.lead, True)
        tk.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ref = filter_read_out(b, f.paces, f.lead, True)
        tn.append(time.perf_counter() - t0)
        same += got == ref
    k50, _ = percentiles(tk)
    n50, _ = percentiles(tn)
    print(f"filter read-out at {len(read_outs)} beliefs of the run: kernel p50 {k50:6.1f} us, numpy reference "
          f"p50 {n50:6.1f} us, ratio {n50 / k50:5.1f}x; the same bits {same}/{len(read_outs)}")

    # --- the window: pruned coarse-to-fine kernel against a naive evaluation ----------
    clock = ClockEstimator(model, [1])
    units = np.arange(-clock.lookback, clock.window + 1, dtype=float)
    offsets = clock.step * units
    prior = -0.5 * (units * clock.step / clock.sigma_s) ** 2
    sample = positions[:: max(1, len(positions) // 200)]
    tk, tnaive, same = [], [], 0
    for xp, s in sample:
        t0 = time.perf_counter()
        a = clock.operator.best_in_window(xp, s, clock.step, clock.lookback, clock.window, True, clock.sigma_s)
        tk.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ll = clock.operator.log_likelihood(xp, np.mod(s + offsets, 2 * np.pi)) + prior
        b = int(np.argmax(ll)) - clock.lookback
        tnaive.append(time.perf_counter() - t0)
        same += a[0] == b
    k50, k99 = percentiles(tk)
    v50, v99 = percentiles(tnaive)
    M = units.size
    print(f"window of {M} samples x K={model.gmm.n_components} components, at {len(sample)} positions of the run:")
    print(f"  compiled coarse-to-fine  p50 {k50:7.1f} us   p99 {k99:7.1f} us")
    print(f"  naive vectorised         p50 {v50:7.1f} us   p99 {v99:7.1f} us   ratio naive/compiled {v50 / k50:6.1f}x")
    print(f"  same best sample as naive: {same}/{len(sample)}")

    # --- forcing terms: the kernel against the batched numpy reference, a point per call --
    fc = ForcingField(model)
    xs = model.goal + np.random.default_rng(0).normal(0.0, 10.0, (500, 3))
    ss = np.linspace(0.0, 2 * np.pi, 500)
    fc(xs[0], ss[0])
    def batched(xv, sv):
        return forcing(model, xv[None, :], np.array([sv]))

    for name, f in (("compiled", fc), ("numpy", batched)):
        t0 = time.perf_counter()
        for xv, sv in zip(xs, ss):
            f(xv, sv)
        per = (time.perf_counter() - t0) / len(ss) * 1e6
        print(f"forcing terms ({name:8s})  {per:7.1f} us per call")

    # --- start clock ------------------------------------------------------------------
    start = ClockEstimator(model, [1], start_samples=1300)
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        start.start(op.X[0])
        times.append(time.perf_counter() - t0)
    print(f"start clock, N2 = 1300:   median {np.median(times) * 1e3:6.2f} ms   (target <= 5 ms)")

    # --- a 20 s MuJoCo trial ------------------------------------------------------------
    # CPU time of this process (the machine is shared; wall time measures the other jobs),
    # and against the bare physics of the same run: mj_step replaying its commands.
    speed = (op.t[-1] - op.t[0]) / 20.0
    for clock, options in (("window", variants[0][1]), ("default", None)):
        trial(model, ds, op, speed, clock, options)


def trial(model, ds, op, speed, clock, options) -> None:
    """A 20 s agent-synchronized MuJoCo trial on ``clock``: CPU time against the bare physics."""
    run_session(model, "agent-sync", ds.rig, ReplayOperator(op, 4.0), ("y",), agent_options=options)  # warm up
    cpu, wall = np.inf, np.inf
    for _ in range(3):
        c0, t0 = time.process_time(), time.perf_counter()
        r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, speed), ("y",), agent_options=options)
        cpu, wall = min(cpu, time.process_time() - c0), min(wall, time.perf_counter() - t0)
    slave = MujocoSlave(ds.rig, model.names, r.X[0], velocity_limit=1.2 * 250.0)
    ctrl = np.ascontiguousarray((r.v_operator + r.v_agent * [1.0, 0.0, 1.0]) * 1e-3)
    c0 = time.process_time()
    for u in ctrl:
        slave.data.ctrl[:] = u
        mujoco.mj_step(slave.model, slave.data)
    phys = time.process_time() - c0
    print(f"simulation ({clock} clock, least of 3): {r.execution_time:5.1f} s trial in {cpu:5.2f} s CPU = "
          f"{r.execution_time / cpu:5.1f}x real time "
          f"(target >= 50x; wall {wall:5.2f} s); a cycle {cpu / phys:4.1f}x the bare mj_step's "
          f"{phys / r.t.size * 1e6:4.1f} us; holes {list(r.events.holes_inserted)}, collisions {r.events.collisions}")
    print("  (bench/simulation.py splits the cycle into physics, agent and the rest)")


if __name__ == "__main__":
    main()

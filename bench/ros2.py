"""Pose-in to command-out latency of ``teleprim serve --ros2`` over loopback DDS, and losses.

Run: ``python bench/ros2.py [--seconds 60] [--rates 500,1000] [--priority 10] [--breakdown]``

For each rate, two processes on one DDS domain over 127.0.0.1 (Cyclone DDS, unicast):
the kinematic robot (``python -m teleprim.interfaces.ros2.kinematic_robot``) integrating the
commanded twist and publishing its pose at the rate, each pose stamped with the wall clock;
and ``teleprim serve MODEL.json --ros2 --mode autonomous`` at the same rate (the agent drives
every axis, so each cycle runs the agent's step). ``serve`` stamps every command with the
pose it was computed from; the robot takes each command as it arrives and records now minus
that stamp: pose published -> DDS -> serve's cycle -> DDS -> command received. Printed
beside the targets (p99 <= 2 ms at 500 Hz; no command lost): p50, p99 and max of that
latency over the run after its first second, the commands ``serve`` published and the robot
received (reliable topic: any difference is a loss), the poses the robot published and
``serve`` took (best effort; the first ones go out before discovery has matched the two).

``--breakdown`` runs the same server in a process of this script (the library's
:class:`~teleprim.interfaces.ros2.serve.Ros2Server`, as ``teleprim serve`` runs it, with its
trace on) and splits each command's latency, matched by stamp, into: pose written -> serve
woke (DDS delivery and the wake-up), -> samples taken, -> command computed (the control law:
the agent's step and the merge), -> command written, -> robot received (DDS back and the
robot's wake-up).

The model: 4 ``teleprim synth`` demos (seed 0) learned by the EM, or ``--model``. With
``--priority`` both processes run under SCHED_FIFO (needs CAP_SYS_NICE), as a robot's
controller would; without it they compete with whatever else the machine runs.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from teleprim.interfaces.ros2.dds import URI_VARIABLE, loopback_config


def _model(path: str | None, folder: Path) -> Path:
    if path is not None:
        return Path(path)
    import teleprim
    from teleprim.data.synth import synthesize

    out = folder / "model.json"
    teleprim.learn(synthesize(4, seed=0).demos, kind="rhythmic").save(out)
    return out


#: The parts of a command's latency the breakdown reports: (name, first time, last time), the
#: times being the trace's columns (stamp, woke, taken, computed, written) and the robot's receipt.
PARTS = (("DDS in + wake", 0, 1), ("take", 1, 2), ("compute", 2, 3), ("write", 3, 4), ("DDS out + robot", 4, 5),
         ("total", 0, 5))


def serve_child(model: str, rate: float, domain: int, seconds: float, trace: str, priority: int | None) -> None:
    """What ``teleprim serve MODEL --ros2 --mode autonomous --units mm`` runs, its trace on,
    written to ``trace`` (JSON) at the end."""
    import teleprim
    from teleprim.interfaces.ros2.serve import Ros2Server, ServeOptions

    if priority is not None:
        from teleprim.interfaces.ros2.tools import realtime

        realtime(priority)
    server = Ros2Server(teleprim.load_model(model), ServeOptions(mode="autonomous", operator_axes=(), rate=rate,
                                                                 domain_id=domain, units="mm"))
    server.trace = []
    c = server.run(seconds)["counters"]
    Path(trace).write_text(json.dumps(server.trace))
    print(f"serve: {c['cycles']} cycles, {c['published']} commands published ({c['zero_commands']} zero), "
          f"{c['poses']} poses, {c['operator']} operator twists, {c['overruns']} overruns", file=sys.stderr)


def breakdown(trace: list, summary: dict, skip: float) -> dict[str, tuple[float, float]]:
    """p50 and p99 (ms) of each of :data:`PARTS` over the commands received after ``skip`` s."""
    rows = {round(r[0], 6): r for r in trace}
    t_first = min(summary["stamps"]) + skip
    times = []
    for stamp, latency in zip(summary["stamps"], summary["latencies"]):
        r = rows.get(round(stamp, 6))
        if r is not None and stamp >= t_first:
            times.append((*r, stamp + latency))
    a = np.asarray(times)
    out = {}
    for name, i, j in PARTS:
        d = (a[:, j] - a[:, i]) * 1e3
        out[name] = (float(np.percentile(d, 50)), float(np.percentile(d, 99)))
    return out


def run(model: Path, rate: float, seconds: float, domain: int, priority: int | None, folder: Path,
        traced: bool = False) -> dict:
    env = dict(os.environ, **{URI_VARIABLE: loopback_config(), "PYTHONUNBUFFERED": "1"})
    prio = [] if priority is None else ["--priority", str(priority)]
    import teleprim

    start = ",".join(repr(float(v) / 1000.0) for v in teleprim.load_model(model).start)
    summary = folder / f"robot_{int(rate)}.json"
    trace = folder / f"trace_{int(rate)}.json"
    if traced:
        cmd = [sys.executable, __file__, "--serve-child", str(model), "--rates", str(rate), "--domain", str(domain),
               "--seconds", str(seconds), "--trace", str(trace), *prio]
    else:
        cmd = [sys.executable, "-m", "teleprim", "serve", str(model), "--ros2", "--mode", "autonomous", "--units", "mm",
               "--rate", str(rate), "--domain-id", str(domain), "--duration", str(seconds), *prio]
    serve = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True, start_new_session=True)
    robot = subprocess.Popen([sys.executable, "-m", "teleprim.interfaces.ros2.kinematic_robot", "--rate", str(rate),
                              "--domain-id", str(domain), f"--start={start}", "--summary", str(summary), *prio],
                             env=env, start_new_session=True)
    try:
        _, err = serve.communicate(timeout=seconds + 120)
        time.sleep(1.0)  # the last commands arrive
    finally:
        for p in (robot, serve):
            if p.poll() is None:
                os.killpg(p.pid, 15)
        robot.wait(timeout=30)
    m = re.search(r"(\d+) cycles, (\d+) commands published \((\d+) zero\), (\d+) poses, .* (\d+) overruns", err)
    if m is None:
        raise RuntimeError(f"serve did not report: {err}")
    cycles, published, _, poses_taken, overruns = (int(g) for g in m.groups())
    s = json.loads(summary.read_text())
    lat = np.asarray(s["latencies"]) * 1e3
    steady = lat[int(rate):]  # after the first second
    parts = breakdown(json.loads(trace.read_text()), s, 1.0) if traced else {}
    return {"parts": parts, "rate": rate, "p50": float(np.percentile(steady, 50)),
            "p99": float(np.percentile(steady, 99)),
            "max": float(steady.max()), "published": published, "received": s["commands_received"],
            "poses_published": s["poses_published"], "poses_taken": poses_taken, "cycles": cycles,
            "overruns": overruns, "n": len(steady)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="500,1000")
    ap.add_argument("--priority", type=int, default=None)
    ap.add_argument("--model", default=None)
    ap.add_argument("--breakdown", action="store_true", help="Split the latency into its parts (see above).")
    ap.add_argument("--serve-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--domain", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--trace", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve_child is not None:
        serve_child(args.serve_child, float(args.rates), args.domain, args.seconds, args.trace, args.priority)
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        model = _model(args.model, folder)
        server = "traced server" if args.breakdown else "teleprim serve"
        print(f"{server} --ros2 over loopback DDS, {args.seconds:g} s per rate, "
              f"{'SCHED_FIFO ' + str(args.priority) if args.priority else 'normal scheduling'}, "
              f"load average {os.getloadavg()[0]:.1f}")
        print(f"{'rate':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'target p99':>10} {'published':>10} "
              f"{'received':>9} {'lost':>5} {'poses sent':>10} {'taken':>7} {'overruns':>8}")
        for k, rate in enumerate(float(r) for r in args.rates.split(",")):
            r = run(model, rate, args.seconds, 200 + k + os.getpid() % 20, args.priority, folder, args.breakdown)
            target = "<= 2" if rate == 500 else "-"
            print(f"{r['rate']:6.0f} {r['p50']:8.3f} {r['p99']:8.3f} {r['max']:8.2f} {target:>10} {r['published']:10d} "
                  f"{r['received']:9d} {r['published'] - r['received']:5d} {r['poses_published']:10d} "
                  f"{r['poses_taken']:7d} {r['overruns']:8d}", flush=True)
            for name, (p50, p99) in r["parts"].items():
                print(f"{'':6} {p50:8.3f} {p99:8.3f}   {name}", flush=True)
        print("targets: p99 <= 2 ms at 500 Hz; no command lost over 60 s")


if __name__ == "__main__":
    main()

"""Pose-in to command-out latency of ``teleprim serve --ros2`` over loopback DDS, and losses.

Run: ``python bench/ros2.py [--seconds 60] [--rates 500,1000] [--priority 10]``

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


def run(model: Path, rate: float, seconds: float, domain: int, priority: int | None, folder: Path) -> dict:
    env = dict(os.environ, **{URI_VARIABLE: loopback_config(), "PYTHONUNBUFFERED": "1"})
    prio = [] if priority is None else ["--priority", str(priority)]
    import teleprim

    start = ",".join(repr(float(v) / 1000.0) for v in teleprim.load_model(model).start)
    summary = folder / f"robot_{int(rate)}.json"
    serve = subprocess.Popen([sys.executable, "-m", "teleprim", "serve", str(model), "--ros2", "--mode", "autonomous",
                              "--units", "mm", "--rate", str(rate), "--domain-id", str(domain),
                              "--duration", str(seconds), *prio],
                             env=env, stderr=subprocess.PIPE, text=True, start_new_session=True)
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
    return {"rate": rate, "p50": float(np.percentile(steady, 50)), "p99": float(np.percentile(steady, 99)),
            "max": float(steady.max()), "published": published, "received": s["commands_received"],
            "poses_published": s["poses_published"], "poses_taken": poses_taken, "cycles": cycles,
            "overruns": overruns, "n": len(steady)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="500,1000")
    ap.add_argument("--priority", type=int, default=None)
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        model = _model(args.model, folder)
        print(f"teleprim serve --ros2 over loopback DDS, {args.seconds:g} s per rate, "
              f"{'SCHED_FIFO ' + str(args.priority) if args.priority else 'normal scheduling'}, "
              f"load average {os.getloadavg()[0]:.1f}")
        print(f"{'rate':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'target p99':>10} {'published':>10} "
              f"{'received':>9} {'lost':>5} {'poses sent':>10} {'taken':>7} {'overruns':>8}")
        for k, rate in enumerate(float(r) for r in args.rates.split(",")):
            r = run(model, rate, args.seconds, 200 + k + os.getpid() % 20, args.priority, folder)
            target = "<= 2" if rate == 500 else "-"
            print(f"{r['rate']:6.0f} {r['p50']:8.3f} {r['p99']:8.3f} {r['max']:8.2f} {target:>10} {r['published']:10d} "
                  f"{r['received']:9d} {r['published'] - r['received']:5d} {r['poses_published']:10d} "
                  f"{r['poses_taken']:7d} {r['overruns']:8d}", flush=True)
        print("targets: p99 <= 2 ms at 500 Hz; no command lost over 60 s")


if __name__ == "__main__":
    main()

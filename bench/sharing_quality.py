"""The paper's Fig. 9 cases across seeds: does agent-synchronized sharing insert every hole?

Run: ``python bench/sharing_quality.py [--seeds 0-5]``

For each seed: learn from 4 ``teleprim synth`` demos; the operator replays a fifth, held-out
demo retimed to the learned cycle's duration (so that 0.5x and 2x are relative to the
learned pace), in the MuJoCo rig. Cases (operator axes, replay speed, autonomy switch):
y at 1x; x,y at 0.5x; y,z at 2x; y at 1x with autonomy from half-way. Prints holes,
collisions and the clock's slope relative to the learned pace per case, and the tally.
"""

from __future__ import annotations

import argparse
import time

from teleprim import learn
from teleprim.data.demos import Demo
from teleprim.data.synth import synthesize
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session

CASES = ((("y",), 1.0, None), (("x", "y"), 0.5, None), (("y", "z"), 2.0, None), (("y",), 1.0, 0.5))


def seeds_arg(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def retimed(demo: Demo, duration: float) -> Demo:
    t = demo.t - demo.t[0]
    return Demo(t=t * duration / t[-1], X=demo.X, names=demo.names, source=demo.source + "-retimed")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=seeds_arg, default=seeds_arg("0-5"))
    args = ap.parse_args()
    ok = {c: 0 for c in range(len(CASES))}
    t0 = time.perf_counter()
    print("seed  case                 holes          collisions  clock slope / learned")
    for seed in args.seeds:
        ds = synthesize(5, seed=seed)
        model = learn(ds.demos[:4], kind="rhythmic")
        op = retimed(ds.demos[4], model.phase.duration)
        for c, (axes, speed, auto) in enumerate(CASES):
            r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, speed), axes, autonomous_after=auto)
            m = r.metrics()
            ok[c] += m["success"]
            label = f"{','.join(axes)} x{speed}" + (" auto@0.5" if auto else "")
            print(f"{seed:4d}  {label:20s} {m['holes_inserted']!s:14s} {m['collisions']:5d}       "
                  f"{m['clock']['relative_slope']:.2f}")
    n = len(args.seeds)
    print("success (all holes, no collision): " + ", ".join(
        f"{','.join(CASES[c][0])} x{CASES[c][1]}{' auto' if CASES[c][2] else ''} {ok[c]}/{n}" for c in ok))
    print(f"wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

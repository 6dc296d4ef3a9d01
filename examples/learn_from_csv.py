"""Learn a primitive from your own CSV recordings and reproduce it.

Usage: python examples/learn_from_csv.py DEMO.csv [DEMO.csv ...]
       python examples/learn_from_csv.py          (makes synthetic demos first)

Each CSV has a header ``t,<dof>,<dof>,...`` with time in seconds first.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

import teleprim
from teleprim.data.synth import synthesize, write_dataset


def main(paths: list[str]) -> None:
    if not paths:
        out = Path(tempfile.mkdtemp(prefix="teleprim-example-"))
        paths = [str(p) for p in write_dataset(synthesize(4, seed=0), out)]
        print(f"no recordings given: wrote synthetic demos to {out}")
    demos = teleprim.load_demos(paths)
    model = teleprim.learn(demos, kind="rhythmic")  # or kind="discrete" for point-to-point
    tr = model.training
    print(f"DOFs {model.names}, reference demo {tr.reference} ({demos[tr.reference].source}), "
          f"K={tr.components}, {tr.iterations} EM iterations")
    traj = model.reproduce(cycles=1.0, dt=0.01)
    print(f"reproduced {traj.t[-1]:.2f} s from phase {traj.start_phase:.3f}; "
          f"start {np.round(traj.X[0], 2)}, end {np.round(traj.X[-1], 2)}")
    model.save("model.json")
    print("saved model.json")


if __name__ == "__main__":
    try:
        main(sys.argv[1:])
    except teleprim.TeleprimError as exc:
        sys.exit(f"error: {exc}")

"""Wall time of a 48-cell sweep on one local process, two local processes and local Ray.

Run: ``python bench/sweep.py [--workers 2]`` (Ray needs ``pip install -e '.[ray]'``)

The sweep: 2 data sets of the synthetic generator (4 demos each, 300 samples, K = 40) x
agent-synchronized runs with the operator replaying the held-out demo at 0.5x, 1x and 2x
the learned pace, on y and on x,y, with the clock's window N = 2000 and 4000, shared to the
end and with autonomy from half-way: 2 x 3 x 2 x 2 x 2 = 48 cells, whole runs. Each engine
runs it from scratch into its own folder (learning the 2 models included); printed are each
wall time, the speed-up over one process measured in the same run, the cells' CPU seconds
per wall second (how much of a shared machine the engine got), and whether the tables are
the same (every column but the cells' own wall and CPU times).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from teleprim.evaluation.sweep import parse_sweep, run_sweep

SWEEP = """
run = "simulate"
[data]
samples = 300
[grid]
dataset = [0, 1]
components = 40
speed = [0.5, 1.0, 2.0]
operator_axes = ["y", "x,y"]
N = [2000, 4000]
autonomous_after = ["never", 0.5]
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2, help="processes, and the CPUs of the local Ray instance")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()
    engines = [("processes", 1), ("processes", args.workers)]
    try:
        import ray  # noqa: F401
    except ImportError:
        print("ray is not installed: pip install -e '.[ray]'; measuring local processes only")
        args.no_ray = True
    if not args.no_ray:
        engines.append(("ray", args.workers))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sweep.toml"
        path.write_text(SWEEP)
        sweep = parse_sweep(path)
        n = len(sweep.cells())
        print(f"{n} cells; {os.cpu_count()} CPUs; load average before: {os.getloadavg()[0]:.1f}")
        times, tables, cpu = {}, {}, {}
        for backend, workers in engines:
            out = Path(tmp) / f"{backend}-{workers}"
            t0 = time.perf_counter()
            res = run_sweep(sweep, out, backend=backend, workers=workers)
            times[backend, workers] = time.perf_counter() - t0
            assert res.computed == n and res.reused == 0
            tables[backend, workers] = pq.read_table(out / "results.parquet").drop(["seconds", "cpu_seconds"])
            cpu[backend, workers] = sum(r["cpu_seconds"] for r in res.rows)
            print(f"{backend:9s} workers={workers}: {times[backend, workers]:6.1f} s wall, cells "
                  f"{sum(r['seconds'] for r in res.rows):.1f} s wall and {cpu[backend, workers]:.1f} CPU-s "
                  f"({res.models_learned} models learned), load average now {os.getloadavg()[0]:.1f}")
        base = times["processes", 1]
        ref = tables["processes", 1]
        # CPU-s of the cells per wall second: how much of the machine the engine got (1 process
        # at most 1); on a shared machine the speed-up is bounded by it, not by the engine.
        print("\n| engine | workers | wall time (s) | speed-up over 1 process | cells' CPU-s per wall s | same table |")
        print("|---|---|---|---|---|---|")
        for (backend, workers), t in times.items():
            same = "yes" if tables[backend, workers].equals(ref) else "NO"
            print(f"| {backend} | {workers} | {t:.1f} | {base / t:.2f} | {cpu[backend, workers] / t:.2f} | {same} |")
        successes = sum(ref.column("success").to_pylist())
        print(f"\n(successful runs: {successes} of {n})")


if __name__ == "__main__":
    main()

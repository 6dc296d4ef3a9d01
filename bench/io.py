"""Loading big demo CSVs: teleprim's reader against raw pyarrow and raw numpy, in one run.

Run: ``python bench/io.py`` (``--rows N``, ``--learn`` for the end-to-end learn of a 3-hour
recording, ``--csv-module`` to add the pure-Python reader teleprim used before).

Writes a 1 kHz, 3-DOF recording of ``--rows`` rows (default 10 million, 2.8 hours, about
420 MB; values with 3 to 6 decimals, as recorders write them) to a temporary folder, then
loads it once per reader, each in a fresh process, so that the peak resident memory
(``getrusage`` ``ru_maxrss``, which sees numpy's and pyarrow's C allocations, unlike
tracemalloc) is that reader's alone:

- ``teleprim``: ``teleprim.load_demo`` (chunked pyarrow parse, every row checked);
- ``pyarrow``: ``pyarrow.csv.read_csv`` of the whole file with float64 column types, then
  ``t`` and ``X`` as numpy arrays (what a loader needs at least);
- ``numpy``: ``numpy.loadtxt(..., delimiter=",", skiprows=1)`` (its C parser, numpy >= 1.23);
- ``csv-module`` (optional): ``csv.reader`` and ``float`` per value, as teleprim did before.

Prints rows per second, peak memory above the bare interpreter's, and ratios to teleprim.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_recording(path: Path, n: int, rate: float = 1000.0) -> None:
    """A ``t,x,y,z`` recording of ``n`` rows at ``rate`` Hz, written in blocks by pyarrow."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    with open(path, "wb") as handle:
        handle.write(b"t,x,y,z\n")
        for start in range(0, n, 1_000_000):
            i = np.arange(start, min(n, start + 1_000_000))
            t = i / rate
            table = pa.table({
                "t": np.round(t, 3),
                "x": np.round(100.0 * np.sin(0.5 * t) + 0.01 * np.sin(37.0 * t), 6),
                "y": np.round(50.0 * np.cos(0.3 * t) + 10.0, 6),
                "z": np.round(20.0 * np.sin(0.7 * t + 1.0), 6),
            })
            sink = pa.BufferOutputStream()
            pacsv.write_csv(table, sink, pacsv.WriteOptions(include_header=False))
            handle.write(sink.getvalue().to_pybytes())


def _load(reader: str, path: str) -> tuple[np.ndarray, np.ndarray]:
    if reader == "teleprim":
        import teleprim

        demo = teleprim.load_demo(path)
        return demo.t, demo.X
    if reader == "pyarrow":
        import pyarrow as pa
        import pyarrow.csv as pacsv

        table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
            column_types={name: pa.float64() for name in "txyz"}))
        t = table.column(0).to_numpy()
        X = np.column_stack([table.column(j).to_numpy() for j in range(1, 4)])
        return t, X
    if reader == "numpy":
        data = np.loadtxt(path, delimiter=",", skiprows=1)
        return data[:, 0], data[:, 1:]
    if reader == "csv-module":
        import csv

        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
        data = np.asarray([[float(c) for c in r] for r in rows[1:]])
        return data[:, 0], data[:, 1:]
    raise SystemExit(f"unknown reader {reader}")


def _resident_kib() -> int:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def child(reader: str, path: str) -> None:
    """Runs in a fresh process: the same imports for every reader, then one timed load."""
    import pyarrow.csv  # noqa: F401  (import cost is not load cost)

    import teleprim  # noqa: F401

    base = _resident_kib()  # resident now; ru_maxrss may hold a transient peak of the imports
    t0, c0 = time.perf_counter(), _cpu_seconds()
    t, X = _load(reader, path)
    seconds, cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"seconds": seconds, "cpu": cpu, "rows": int(t.shape[0]), "peak_kib": peak,
                      "base_kib": base, "checksum": float(t[-1] + X[-1].sum())}))


def child_learn(path: str) -> None:
    """Runs in a fresh process: ``teleprim learn`` of two copies of the recording."""
    from teleprim.cli import main as cli_main

    out = Path(path).with_name("model.json")
    t0 = time.perf_counter()
    status = cli_main(["learn", path, path, "--samples", "1000", "-q", "-o", str(out)])
    seconds = time.perf_counter() - t0
    model = json.loads(out.read_text()) if status == 0 else {}
    print(json.dumps({"seconds": seconds, "status": status,
                      "peak_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                      "components": model.get("training", {}).get("components")}))


def run_child(*args: str) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True,
                          text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"child {args} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, default=10_000_000)
    parser.add_argument("--learn", action="store_true",
                        help="also time `teleprim learn` of a 3-hour 1 kHz recording (10.8M rows)")
    parser.add_argument("--csv-module", action="store_true", help="add the pure-Python reader")
    parser.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child_learn(args.child[1]) if args.child[0] == "learn" else child(*args.child)
        return

    readers = ["teleprim", "pyarrow", "numpy"] + (["csv-module"] if args.csv_module else [])
    with tempfile.TemporaryDirectory(prefix="teleprim-bench-io-") as tmp:
        path = Path(tmp) / "recording.csv"
        t0 = time.perf_counter()
        write_recording(path, args.rows)
        size = path.stat().st_size
        print(f"{args.rows} rows x 3 DOFs, {size / 1e6:.0f} MB, written in {time.perf_counter() - t0:.1f} s;"
              f" load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        output_mb = args.rows * 4 * 8 / 2**20
        results = {r: run_child(r, str(path)) for r in readers}
        checks = {round(r["checksum"], 6) for r in results.values()}
        assert len(checks) == 1, f"readers disagree: {results}"
        ref = results["teleprim"]
        print(f"{'reader':12s} {'wall s':>7s} {'Mrows/s':>8s} {'CPU s':>7s} {'Mrows/CPU-s':>12s}"
              f" {'peak MiB':>9s} {'above start':>12s} {'CPU / teleprim':>15s}")
        for name, r in results.items():
            assert r["rows"] == args.rows
            above = (r["peak_kib"] - r["base_kib"]) / 1024
            print(f"{name:12s} {r['seconds']:7.2f} {args.rows / r['seconds'] / 1e6:8.2f} {r['cpu']:7.2f}"
                  f" {args.rows / r['cpu'] / 1e6:12.2f} {r['peak_kib'] / 1024:9.0f} {above:12.0f}"
                  f" {r['cpu'] / ref['cpu']:14.2f}x")
        print(f"(the arrays themselves: {output_mb:.0f} MiB; teleprim's peak above the process at the start "
              f"of the load is {(ref['peak_kib'] - ref['base_kib']) / 1024 / output_mb:.2f}x of that. "
              f"CPU time is the measure on a shared machine: wall time counts other processes' turns)")

        if args.learn:
            n = 3 * 3600 * 1000
            big = Path(tmp) / "three_hours.csv"
            write_recording(big, n)
            r = run_child("learn", str(big))
            print(f"teleprim learn of two 3-hour 1 kHz recordings ({n} rows each, {big.stat().st_size / 1e6:.0f} MB),"
                  f" re-sampled to 1000 samples: exit {r['status']}, {r['seconds']:.1f} s end to end,"
                  f" peak {r['peak_kib'] / 1024:.0f} MiB, K = {r['components']}")


if __name__ == "__main__":
    main()

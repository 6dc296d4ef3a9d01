"""ROS 2 bags in, MCAP out: how fast and in how much memory.

Run: ``python bench/bags.py`` (``--messages N``, default 300,000: five minutes of a 1 kHz
end-effector pose; ``--rows R`` for the MCAP side, default 30,000: a 30 s run).

- **Bags in.** Writes, with rosbags' writer, one bag per storage (sqlite3, MCAP) holding
  ``N`` ``geometry_msgs/msg/PoseStamped`` on ``/ee_pose`` and, interleaved, ``N / 10``
  messages of 10 kB on ``/camera`` (``std_msgs/msg/UInt8MultiArray``, standing for images
  that a demo never needs), then loads ``/ee_pose`` with ``teleprim.data.rosbag.load_bag``
  in a fresh process: wall time, messages per second, and peak resident memory
  (``ru_maxrss``) above the bare interpreter with teleprim and rosbags imported.
- **MCAP out.** ``teleprim.interfaces.foxglove.write_mcap`` of a synthetic run of ``R`` rows
  (the 8 channels, every row), in a fresh process after one warm-up write: wall time,
  microseconds per row, file size, and peak resident memory above the process before the
  write (the file is streamed to disk: it does not grow with ``R`` beyond the run's arrays).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_LOAD = """
import json, resource, sys, time
import teleprim.data.rosbag, rosbags.rosbag2, rosbags.typesys
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
(demo,) = teleprim.data.rosbag.load_bag(sys.argv[1], topic="/ee_pose", units="mm")
wall = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"wall": wall, "samples": demo.n_samples, "peak_mb": (peak - base) / 1024}))
"""


def write_bag(path: Path, storage: str, n: int) -> float:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    t0 = time.perf_counter()
    image = np.zeros(10_000, dtype=np.uint8)
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    blob = store.serialize_cdr(T["std_msgs/msg/UInt8MultiArray"](layout=layout, data=image),
                               "std_msgs/msg/UInt8MultiArray")
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        pose = writer.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        camera = writer.add_connection("/camera", "std_msgs/msg/UInt8MultiArray", typestore=store)
        for i in range(n):
            ns = 1_700_000_000 * 10**9 + i * 1_000_000
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                                                      nanosec=ns % 10**9),
                                                frame_id="world"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.1 * np.sin(i * 1e-3), y=0.0, z=0.2),
                    orientation=q))
            writer.write(pose, ns, store.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
            if i % 10 == 0:
                writer.write(camera, ns, blob)
    return time.perf_counter() - t0


def bags_in(n: int) -> None:
    print(f"bags in: {n} PoseStamped + {n // 10} x 10 kB on another topic")
    print(f"{'storage':8} {'bag MB':>8} {'load s':>8} {'msg/s':>10} {'peak MB':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for storage in ("sqlite3", "mcap"):
            bag = Path(tmp) / storage
            write_bag(bag, storage, n)
            size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
            out = subprocess.run([sys.executable, "-c", _LOAD, str(bag)], check=True, capture_output=True,
                                 text=True).stdout
            r = json.loads(out)
            assert r["samples"] == n
            print(f"{storage:8} {size:8.1f} {r['wall']:8.2f} {n / r['wall']:10.0f} {r['peak_mb']:8.1f}")


_WRITE = """
import json, os, resource, sys, time
import numpy as np
from teleprim.data.synth import synth_rig
from teleprim.interfaces.foxglove import write_mcap
from teleprim.sharing.loop import SessionResult

def run(rows):
    rng = np.random.default_rng(0)
    t = np.arange(rows) * 1e-3
    return SessionResult(t=t, s=t * 0.5, X=rng.normal(0, 10, (rows, 3)), v_operator=rng.normal(0, 50, (rows, 3)),
                         v_agent=rng.normal(0, 50, (rows, 3)), force=np.abs(rng.normal(0, 1, rows)),
                         autonomous=np.zeros(rows, bool), names=("x", "y", "z"), mode="agent-sync",
                         settings={"operator_axes": ["y"]}, cyclic=True)

rows, folder = int(sys.argv[1]), sys.argv[2]
result = run(rows)
write_mcap(os.path.join(folder, "warm.mcap"), run(100), synth_rig())  # imports, MuJoCo's plate, first calls
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
write_mcap(os.path.join(folder, "run.mcap"), result, synth_rig())
wall = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
size = os.path.getsize(os.path.join(folder, "run.mcap"))
print(json.dumps({"wall": wall, "size": size, "peak_mb": (peak - base) / 1024}))
"""


def mcap_out(rows: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", _WRITE, str(rows), tmp], check=True, capture_output=True,
                             text=True).stdout
    r = json.loads(out)
    print(f"MCAP out: {rows} rows in {r['wall']:.2f} s ({r['wall'] / rows * 1e6:.0f} us a row), "
          f"{r['size'] / 1e6:.1f} MB, peak memory +{r['peak_mb']:.1f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--messages", type=int, default=300_000)
    parser.add_argument("--rows", type=int, default=30_000)
    args = parser.parse_args()
    bags_in(args.messages)
    mcap_out(args.rows)


if __name__ == "__main__":
    main()

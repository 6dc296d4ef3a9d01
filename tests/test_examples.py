"""The scripts under examples/ run as documented."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import teleprim

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_learn_from_csv_example(tmp_path):
    from teleprim.data.synth import synthesize, write_dataset

    paths = write_dataset(synthesize(3, seed=1), tmp_path / "demos")
    out = subprocess.run([sys.executable, str(EXAMPLES / "learn_from_csv.py"), *map(str, paths)],
                         cwd=tmp_path, check=False, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "reference demo" in out.stdout
    model = teleprim.load_model(tmp_path / "model.json")
    assert model.names == ("x", "y", "z") and model.training.sources == [str(p) for p in paths]


def test_learn_from_csv_example_reports_bad_input(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n")
    out = subprocess.run([sys.executable, str(EXAMPLES / "learn_from_csv.py"), str(bad), str(bad)],
                         cwd=tmp_path, check=False, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "bad.csv" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "model.json").exists()


def test_agent_loop_example_runs_a_whole_cycle(tmp_path):
    out = subprocess.run([sys.executable, str(EXAMPLES / "agent_loop.py")], cwd=tmp_path,
                         check=False, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "cycle wrapped: True" in out.stdout  # the agent's clock went round once


def test_custom_slave_example_runs_the_loop_on_its_own_slave(tmp_path):
    import re

    out = subprocess.run([sys.executable, str(EXAMPLES / "custom_slave.py")], cwd=tmp_path,
                         check=False, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    found = re.search(r"(\d+) cycles; the agent's clock ran at ([\d.]+)x the learned pace", out.stdout)
    assert found, out.stdout
    assert int(found.group(1)) > 1000  # a whole held-out demo at 1 kHz, not an early stop
    assert 0.5 < float(found.group(2)) < 2.0  # the clock followed the operator's pace


def test_learn_from_bag_example(tmp_path):
    """The ROS user's example: a bag written with rosbags (three reaching demos in metres,
    split at a marker topic), learned in mm; what it prints and saves is the bag's."""
    import os
    import re

    import numpy as np

    env = {**os.environ, "TMPDIR": str(tmp_path)}  # where the example writes its bag
    out = subprocess.run([sys.executable, str(EXAMPLES / "learn_from_bag.py")], cwd=tmp_path,
                         check=False, capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    bag = re.search(r"no bag given: wrote (\S+)", out.stdout).group(1)
    assert bag.startswith(str(tmp_path))
    durations = [float(d) for d in re.findall(r"#\d: \d+ poses, ([\d.]+) s, in mm", out.stdout)]
    assert durations == [2.0, 2.6, 2.3]  # the three demos between the markers, each at its own pace
    model = teleprim.load_model(tmp_path / "model.json")
    assert model.units == "mm" and model.names == ("x", "y", "z")
    assert model.training.sources == [f"{bag}:/ee_pose#{k}" for k in range(3)]
    # The written goal, 0.45, 0.12, 0.10 m, in mm (each demo's own within 3 mm of it).
    assert np.allclose(model.goal, [450.0, 120.0, 100.0], atol=10.0)
    end = re.search(r"end \[([-\d. ]+)\] mm", out.stdout).group(1)
    assert np.allclose(np.array(end.split(), float), model.goal, atol=2.0)
    # Given the bag it wrote, the example learns the same again.
    again = subprocess.run([sys.executable, str(EXAMPLES / "learn_from_bag.py"), bag], cwd=tmp_path,
                           check=False, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert teleprim.load_model(tmp_path / "model.json").goal.tolist() == model.goal.tolist()


def test_learn_from_bag_example_reports_a_missing_topic(tmp_path):
    import runpy

    bag = runpy.run_path(str(EXAMPLES / "learn_from_bag.py"))["write_example_bag"](tmp_path / "bag")
    out = subprocess.run([sys.executable, str(EXAMPLES / "learn_from_bag.py"), str(bag), "--topic", "/ee_pos"],
                         cwd=tmp_path, check=False, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert out.stderr.startswith(f"error: {bag}") and "/ee_pose" in out.stderr and "/demo_start" in out.stderr
    assert not (tmp_path / "model.json").exists()

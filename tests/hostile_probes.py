"""Probe the ``teleprim`` command as a hostile but realistic user would, and count contract breaks.

Run it as a script (it is not collected by pytest; ``tests/test_hostile_*.py`` hold the
unit tests of each family)::

    python tests/hostile_probes.py [--workers 2] [--only SUBSTRING] [-v]

Every probe runs the installed console script in a fresh process, in a scratch folder of its
own, with a timeout. The contract, checked for each probe:

- exit status 0 or 2 (or 130/143 for the interrupt probes), never a timeout;
- on exit 2: exactly one line on stderr, starting ``teleprim: error:``, and nothing written:
  the scratch folder holds the same files with the same contents as before (no output, no
  temporary file), special files are still special files;
- never a traceback or a Python warning on stderr;
- inputs are never modified, whatever the exit status.

The values are chosen independently of the ones in the issue that reported the families
(issue 15), so the probes test the families, not the examples.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TIMEOUT = 120.0


@dataclass
class Probe:
    """One hostile call: ``setup(dir)`` prepares the folder and returns the argv after ``teleprim``."""

    family: str
    name: str
    setup: Callable[[Path], list[str]]
    expect: tuple[int, ...] = (2,)
    signal_after: float | None = None
    sig: int = signal.SIGINT
    api: bool = False


@dataclass
class Outcome:
    probe: Probe
    ok: bool
    why: list[str] = field(default_factory=list)
    rc: int | None = None
    stderr: str = ""


# --- fixtures, built once ----------------------------------------------------------------


def _console() -> list[str]:
    here = Path(sys.executable).parent / "teleprim"
    return [str(here)] if here.exists() else [shutil.which("teleprim") or "teleprim"]


def write_demo(path: Path, t: np.ndarray, X: np.ndarray, names=("x", "y", "z")) -> Path:
    with open(path, "w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["t", *names])
        for ti, row in zip(t, X):
            w.writerow([repr(float(ti)), *(repr(float(v)) for v in row)])
    return path


def build_fixtures(root: Path) -> Path:
    """Synthetic demos, their rig and a learned model, in ``root``."""
    subprocess.run([*_console(), "synth", str(root / "data"), "--demos", "3", "--seed", "7"], check=True,
                   capture_output=True)
    demos = sorted((root / "data").glob("demo_*.csv"))
    subprocess.run([*_console(), "learn", *map(str, demos[:2]), "--samples", "300", "--components", "30",
                    "-o", str(root / "model.json"), "-q"], check=True, capture_output=True)
    subprocess.run([*_console(), "learn", *map(str, demos[:2]), "--kind", "discrete", "--samples", "200",
                    "--components", "20", "-o", str(root / "discrete.json"), "-q"], check=True,
                   capture_output=True)
    return root


FIX: Path = Path()


def demos(d: Path, n: int = 2) -> list[str]:
    out = []
    for i, src in enumerate(sorted((FIX / "data").glob("demo_*.csv"))[:n]):
        dst = d / f"in_{i}.csv"
        shutil.copy(src, dst)
        out.append(str(dst))
    return out


def model(d: Path, which: str = "model.json") -> str:
    dst = d / "in_model.json"
    shutil.copy(FIX / which, dst)
    return str(dst)


def rig(d: Path) -> str:
    dst = d / "in_rig.json"
    shutil.copy(FIX / "data" / "rig.json", dst)
    return str(dst)


def model_with(d: Path, edit: Callable[[dict], None], which: str = "model.json") -> str:
    m = json.loads((FIX / which).read_text())
    edit(m)
    dst = d / "in_model.json"
    dst.write_text(json.dumps(m))
    return str(dst)


def rig_with(d: Path, edit: Callable[[dict], None]) -> str:
    r = json.loads((FIX / "data" / "rig.json").read_text())
    edit(r)
    dst = d / "in_rig.json"
    dst.write_text(json.dumps(r))
    return str(dst)


def raw(d: Path, name: str, text: str) -> str:
    (d / name).write_text(text)
    return str(d / name)


def demo_values(d: Path, name: str, fn: Callable[[np.ndarray, np.ndarray], tuple]) -> str:
    src = min((FIX / "data").glob("demo_*.csv"))
    arr = np.loadtxt(src, delimiter=",", skiprows=1)
    t, X = fn(arr[:, 0].copy(), arr[:, 1:].copy())
    return str(write_demo(d / name, t, X))


FAST = ["--samples", "200", "--components", "20", "-q"]


# --- the families --------------------------------------------------------------------------


def probes() -> list[Probe]:
    P: list[Probe] = []

    def add(family: str, name: str, setup, **kw) -> None:
        P.append(Probe(family, name, setup, **kw))

    # Data loss: an output that is an input, or two outputs on one path.
    add("overwrite", "learn -o first demo", lambda d: ["learn", *(ds := demos(d)), "-o", ds[0], *FAST])
    add("overwrite", "learn -o second demo via ..", lambda d: (
        (d / "sub").mkdir(), ["learn", *(ds := demos(d)), "-o", str(d / "sub" / ".." / Path(ds[1]).name), *FAST])[1])
    add("overwrite", "learn -o symlink to demo", lambda d: (
        os.symlink((ds := demos(d))[0], d / "link.json"), ["learn", *ds, "-o", str(d / "link.json"), *FAST])[1])
    add("overwrite", "learn -o hard link to demo", lambda d: (
        os.link((ds := demos(d))[1], d / "hard.json"), ["learn", *ds, "-o", str(d / "hard.json"), *FAST])[1])
    add("overwrite", "learn --phases demo", lambda d: ["learn", *(ds := demos(d)), "-o", str(d / "m.json"),
                                                     "--phases", ds[1], *FAST])
    add("overwrite", "learn -o X --phases X", lambda d: ["learn", *demos(d), "-o", str(d / "same"),
                                                        "--phases", str(d / "same"), *FAST])
    add("overwrite", "reproduce -o model", lambda d: ["reproduce", (m := model(d)), "-o", m])
    add("overwrite", "reproduce -o model via ./", lambda d: ["reproduce", (m := model(d)), "-o",
                                                            str(Path(m).parent / "." / Path(m).name)])
    add("overwrite", "simulate -o model", lambda d: ["simulate", (m := model(d)), "--mode", "autonomous", "-o", m])
    add("overwrite", "simulate --metrics model", lambda d: ["simulate", (m := model(d)), "--mode", "autonomous",
                                                           "-o", str(d / "run.csv"), "--metrics", m])
    add("overwrite", "simulate -o operator", lambda d: ["simulate", model(d), "--operator", (o := demos(d, 1)[0]),
                                                       "-o", o])
    add("overwrite", "simulate -o rig", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                                  (r := rig(d)), "-o", r])
    add("overwrite", "simulate -o X --metrics X", lambda d: ["simulate", model(d), "--mode", "autonomous",
                                                            "-o", str(d / "r"), "--metrics", str(d / "r")])
    add("overwrite", "synth into folder with demos", lambda d: (
        (d / "out").mkdir(), (d / "out" / "demo_00.csv").write_text("t,x\nmine\n"),
        ["synth", str(d / "out"), "--demos", "2"])[2])
    # Special files at the output path.
    add("special-out", "learn -o FIFO", lambda d: (os.mkfifo(d / "fifo"), ["learn", *demos(d), "-o",
                                                                             str(d / "fifo"), *FAST])[1])
    add("special-out", "reproduce -o char device", lambda d: (
        os.mknod(d / "null", stat.S_IFCHR | 0o666, os.makedev(1, 3)),
        ["reproduce", model(d), "-o", str(d / "null")])[1])
    add("special-out", "reproduce -o symlink to FIFO", lambda d: (
        os.mkfifo(d / "f2"), os.symlink(d / "f2", d / "l2"), ["reproduce", model(d), "-o", str(d / "l2")])[2])

    # Huge but finite numbers in demos.
    add("huge", "one cell 1e305", lambda d: ["learn", demo_values(d, "a.csv", lambda t, X: (
        t, np.where(np.arange(X.size).reshape(X.shape) == 77, 1e305, X))), *demos(d, 1), "-o", str(d / "m.json"),
        *FAST])
    add("huge", "positions near 1e300", lambda d: ["learn", demo_values(d, "a.csv", lambda t, X: (t, X * 1e298)),
                                                 demo_values(d, "b.csv", lambda t, X: (t, X * 1e298 + 1e290)),
                                                 "-o", str(d / "m.json"), *FAST])
    add("huge", "demo scaled 1e180", lambda d: ["learn", demo_values(d, "a.csv", lambda t, X: (t, X * 1e180)),
                                              *demos(d, 1), "-o", str(d / "m.json"), *FAST])
    add("huge", "time ending at 1e307", lambda d: ["learn", demo_values(d, "a.csv", lambda t, X: (
        np.concatenate([t[:-1], [1e307]]), X)), *demos(d, 1), "-o", str(d / "m.json"), *FAST])
    add("huge", "time steps of 1e-290", lambda d: ["learn", demo_values(d, "a.csv", lambda t, X: (t * 1e-290, X)),
                                                 *demos(d, 1), "-o", str(d / "m.json"), *FAST])
    add("huge", "time offset 1e17 (steps below resolution)", lambda d: [
        "learn", demo_values(d, "a.csv", lambda t, X: (t + 1e17, X)), *demos(d, 1), "-o", str(d / "m.json"), *FAST])

    # Nonsense models.
    def dmp_set(key, value):
        def edit(m):
            m["dmp"][key] = value
        return edit

    for key, val in [("goal", [1e305, 0, 0]), ("amplitude", [3e306, 1, 1]), ("alpha_x", 5e307),
                     ("beta_x", 1e-300), ("start", [0, -1e304, 0])]:
        add("model", f"dmp.{key} = {val}", lambda d, key=key, val=val: [
            "reproduce", model_with(d, dmp_set(key, val)), "-o", str(d / "t.csv")])
    add("model", "circular as a string", lambda d: ["reproduce", model_with(
        d, lambda m: m["gmm"].__setitem__("circular", "7")), "-o", str(d / "t.csv")])
    add("model", "unknown key in dmp.phase", lambda d: ["reproduce", model_with(
        d, lambda m: m["dmp"]["phase"].__setitem__("speedup", 3)), "-o", str(d / "t.csv")])
    add("model", "unknown top-level key", lambda d: ["reproduce", model_with(
        d, lambda m: m.__setitem__("extra", {"a": 1})), "-o", str(d / "t.csv")])
    add("model", "duration 1e307", lambda d: ["reproduce", model_with(
        d, lambda m: m["dmp"]["phase"].__setitem__("duration", 1e307)), "-o", str(d / "t.csv")])
    add("model", "duration a 500-digit integer", lambda d: ["reproduce", raw(
        d, "m.json", json.dumps(json.loads((FIX / "model.json").read_text())).replace(
            '"duration": ', '"duration": ' + "9" * 500 + ", \"_x\": ", 1)), "-o", str(d / "t.csv")])
    add("model", "priors as 300-digit integers", lambda d: ["reproduce", model_with(
        d, lambda m: m["gmm"].__setitem__("priors", [int("7" * 300)] * len(m["gmm"]["priors"]))),
        "-o", str(d / "t.csv")])
    add("model", "priors negative", lambda d: ["reproduce", model_with(
        d, lambda m: m["gmm"].__setitem__("priors", [-1.0] + m["gmm"]["priors"][1:])), "-o", str(d / "t.csv")])
    add("model", "a covariance not positive definite", lambda d: ["reproduce", model_with(
        d, lambda m: m["gmm"]["covariances"].__setitem__(0, (-np.eye(len(m["gmm"]["means"][0]))).tolist())),
        "-o", str(d / "t.csv")])
    add("model", "means of 1e306", lambda d: ["reproduce", model_with(
        d, lambda m: m["gmm"].__setitem__("means", (np.array(m["gmm"]["means"]) * 0 + 1e306).tolist())),
        "-o", str(d / "t.csv")])
    add("model", "boolean as scaled entry string", lambda d: ["reproduce", model_with(
        d, lambda m: m["dmp"].__setitem__("scaled", ["yes", "no", "1"])), "-o", str(d / "t.csv")])
    add("model", "nested 3000 deep", lambda d: ["reproduce", raw(d, "m.json", "[" * 3000 + "]" * 3000),
                                               "-o", str(d / "t.csv")])
    add("model", "nested 200000 deep inside a valid model", lambda d: [
        "reproduce", raw(d, "m.json", (FIX / "model.json").read_text().rstrip()[:-1]
                         + ', "deep": ' + "[" * 200000 + "]" * 200000 + "}"), "-o", str(d / "t.csv")])
    add("model", "K = 20000 components", lambda d: ["reproduce", model_with(d, _many_components), "-o",
                                                   str(d / "t.csv")])

    # Special files as inputs.
    for what in ("demo", "model", "rig"):
        for dev in ("/dev/zero", "/dev/urandom"):
            add("special-in", f"{dev} as {what}", lambda d, what=what, dev=dev: _special_input(d, what, dev))
        add("special-in", f"FIFO without writer as {what}", lambda d, what=what: (
            os.mkfifo(d / "fifo_in"), _special_input(d, what, str(d / "fifo_in")))[1])
        add("special-in", f"directory as {what}", lambda d, what=what: (
            (d / "adir").mkdir(), _special_input(d, what, str(d / "adir")))[1])
    add("special-in", "/proc/self/mem as demo", lambda d: ["learn", "/proc/self/mem", *demos(d, 1), "-o",
                                                          str(d / "m.json"), *FAST])
    add("special-in", "/proc/self/maps as model", lambda d: ["reproduce", "/proc/self/maps", "-o",
                                                            str(d / "t.csv")])
    add("special-in", "FIFO as operator recording", lambda d: (os.mkfifo(d / "op"), [
        "simulate", model(d), "--operator", str(d / "op"), "-o", str(d / "r.csv")])[1])

    # Options.
    add("options", "--speed 1e-7", lambda d: ["simulate", model(d), "--operator", demos(d, 1)[0], "--speed",
                                              "1e-7", "-o", str(d / "r.csv")])
    add("options", "--speed 1e9", lambda d: ["simulate", model(d), "--operator", demos(d, 1)[0], "--speed",
                                             "1e9", "-o", str(d / "r.csv")])
    add("options", "--operator-axes z,z", lambda d: ["simulate", model(d), "--operator", demos(d, 1)[0],
                                                     "--operator-axes", "z,z", "-o", str(d / "r.csv")])
    add("options", "--operator-axes x,y,x", lambda d: ["study", model(d), "--operator-axes", "x,y,x",
                                                       "--subjects", "1", "--trials", "1", "-o", str(d / "s")])
    add("options", "simulate --seed -3", lambda d: ["simulate", model(d), "--operator", "reactive", "--seed", "-3",
                                                    "-o", str(d / "r.csv")])
    add("options", "study --seed -2", lambda d: ["study", model(d), "--seed", "-2", "--subjects", "1", "--trials",
                                                 "1", "-o", str(d / "s")])
    add("options", "synth --seed -9", lambda d: ["synth", str(d / "s"), "--seed", "-9"])
    add("options", "synth --seed 2**70", lambda d: ["synth", str(d / "s"), "--seed", str(2**70)])
    add("options", "learn --seed -1", lambda d: ["learn", *demos(d), "--seed", "-1", "-o", str(d / "m.json"), *FAST])
    add("options", "reproduce --start 1e306,0,0", lambda d: ["reproduce", model(d), "--start", "1e306,0,0",
                                                             "-o", str(d / "t.csv")])
    add("options", "reproduce --goal 0,-5e307,0 (discrete)", lambda d: [
        "reproduce", model(d, "discrete.json"), "--goal", "0,-5e307,0", "-o", str(d / "t.csv")])
    add("options", "reproduce --cycles 1e12", lambda d: ["reproduce", model(d), "--cycles", "1e12", "-o",
                                                         str(d / "t.csv")])
    add("options", "reproduce --dt 1e-12", lambda d: ["reproduce", model(d), "--dt", "1e-12", "-o",
                                                      str(d / "t.csv")])
    add("options", "reproduce --tau 1e-12", lambda d: ["reproduce", model(d), "--tau", "1e-12", "-o",
                                                       str(d / "t.csv")])
    add("options", "reproduce --tau 1e12", lambda d: ["reproduce", model(d), "--tau", "1e12", "-o",
                                                      str(d / "t.csv")])
    add("options", "learn --samples 10**9", lambda d: ["learn", *demos(d), "--samples", str(10**9), "-o",
                                                       str(d / "m.json"), "-q"])
    add("options", "learn --components 10**6", lambda d: ["learn", *demos(d), "--components", str(10**6), "-o",
                                                          str(d / "m.json"), "-q"])
    add("options", "synth --demos 10**8", lambda d: ["synth", str(d / "s"), "--demos", str(10**8)])
    add("options", "study --subjects 10**7", lambda d: ["study", model(d), "--subjects", str(10**7), "-o",
                                                        str(d / "s")])

    # Rigs.
    add("rig", "hole radius a 400-digit integer", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                                            raw(d, "r.json", (FIX / "data" / "rig.json").read_text()
                                                                .replace('"hole_radius": 6', '"hole_radius": '
                                                                         + "6" * 400)), "-o", str(d / "r.csv")])
    add("rig", "plate height 1e307", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                               rig_with(d, lambda r: r.__setitem__("plate_height", 1e307)),
                                               "-o", str(d / "r.csv")])
    add("rig", "rig nested in a rig", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                                rig_with(d, lambda r: r.__setitem__("holes", {"rig": dict(r)})),
                                                "-o", str(d / "r.csv")])
    add("rig", "overlapping holes", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                              rig_with(d, lambda r: r.__setitem__("holes", [[0, 0], [1, 1]])),
                                              "-o", str(d / "r.csv")])
    add("rig", "unknown key", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                        rig_with(d, lambda r: r.__setitem__("holez", [])), "-o", str(d / "r.csv")])
    add("rig", "peg wider than hole", lambda d: ["simulate", model(d), "--mode", "autonomous", "--rig",
                                                rig_with(d, lambda r: r.__setitem__("peg_radius", 9)),
                                                "-o", str(d / "r.csv")])

    # Interrupts: the previous output survives, nothing is left, the status says so.
    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        for delay in (0.05, 0.4, 1.5):
            add("interrupt", f"learn, {signal.Signals(sig).name} after {delay} s", lambda d: (
                (d / "m.json").write_text("previous\n"), ["learn", *demos(d), "-o", str(d / "m.json"),
                                                           "--samples", "600"])[1],
                expect=(code, 0), signal_after=delay, sig=sig)
        add("interrupt", f"study --workers 2, {signal.Signals(sig).name} after 3 s", lambda d: [
            "study", model(d), "--subjects", "2", "--trials", "2", "--workers", "2", "-o", str(d / "s")],
            expect=(code, 0), signal_after=3.0, sig=sig)
    return P


def _many_components(m: dict) -> None:
    K = 20000
    g = m["gmm"]
    g["priors"] = [1.0 / K] * K
    g["means"] = [g["means"][0]] * K
    g["covariances"] = [g["covariances"][0]] * K


def _special_input(d: Path, what: str, path: str) -> list[str]:
    if what == "demo":
        return ["learn", path, *demos(d, 1), "-o", str(d / "m.json"), *FAST]
    if what == "model":
        return ["reproduce", path, "-o", str(d / "t.csv")]
    return ["simulate", model(d), "--mode", "autonomous", "--rig", path, "-o", str(d / "r.csv")]


# --- running and judging --------------------------------------------------------------------


def snapshot(d: Path) -> dict[str, tuple[str, str]]:
    """Every entry under ``d``: its type and, for regular files, a hash of its contents."""
    out = {}
    for p in sorted(d.rglob("*")):
        st = os.lstat(p)
        if stat.S_ISREG(st.st_mode):
            out[str(p.relative_to(d))] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
        elif stat.S_ISLNK(st.st_mode):
            out[str(p.relative_to(d))] = ("link", os.readlink(p))
        else:
            out[str(p.relative_to(d))] = (stat.filemode(st.st_mode)[0], "")
    return out


def children_of(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(entry.name))
    return kids


def run_probe(probe: Probe) -> Outcome:
    with tempfile.TemporaryDirectory(prefix="probe-") as tmp:
        d = Path(tmp)
        argv = probe.setup(d)
        before = snapshot(d)
        inputs = {k: v for k, v in before.items() if k.startswith("in_") or k.endswith(".csv") or k == "m.json"}
        proc = subprocess.Popen([*_console(), *argv], cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                stdin=subprocess.DEVNULL, text=True, start_new_session=True)
        why: list[str] = []
        grandkids: list[int] = []
        try:
            if probe.signal_after is not None:
                time.sleep(probe.signal_after)
                grandkids = children_of(proc.pid)
                proc.send_signal(probe.sig)
            _out, err = proc.communicate(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _out, err = proc.communicate()
            why.append(f"timed out after {TIMEOUT:.0f} s")
        rc = proc.returncode
        if probe.signal_after is not None:
            time.sleep(0.5)
            alive = [k for k in grandkids if Path(f"/proc/{k}").exists()
                     and "Z" not in (Path(f"/proc/{k}/stat").read_text().rsplit(")", 1)[1].split()[0])]
            if alive:
                why.append(f"{len(alive)} worker process(es) outlived the command")
                for k in alive:
                    os.kill(k, signal.SIGKILL)
        after = snapshot(d)
        if rc not in probe.expect:
            why.append(f"exit status {rc}, expected {' or '.join(map(str, probe.expect))}")
        if "Traceback" in err:
            why.append("traceback on stderr")
        if "Warning" in err:
            why.append("a Python warning on stderr")
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if rc == 2 and (len(lines) != 1 or not lines[0].startswith("teleprim: error:")):
            why.append(f"{len(lines)} lines on stderr, expected one 'teleprim: error:' line")
        if rc != 0 and after != before:
            changed = sorted(set(after) ^ set(before) | {k for k in after if k in before and after[k] != before[k]})
            if probe.family == "interrupt" and rc == 0:
                pass
            else:
                why.append(f"files changed on failure: {changed[:4]}")
        for k, v in inputs.items():
            if after.get(k) != v and not (probe.family == "interrupt" and rc == 0):
                why.append(f"input {k} modified")
        return Outcome(probe, not why, why, rc, err)


def main() -> int:
    global FIX
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default=None, help="Run only probes whose family or name contains this.")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="probe-fixtures-") as tmp:
        FIX = build_fixtures(Path(tmp))
        chosen = [p for p in probes() if args.only is None or args.only in p.family or args.only in p.name]
        with ThreadPoolExecutor(args.workers) as pool:
            outcomes = list(pool.map(run_probe, chosen))
    by_family: dict[str, list[Outcome]] = {}
    for o in outcomes:
        by_family.setdefault(o.probe.family, []).append(o)
    for family, items in by_family.items():
        held = sum(o.ok for o in items)
        print(f"{family:12s} {held:3d} of {len(items):3d} hold the contract")
        for o in items:
            if not o.ok or args.verbose:
                tail = o.stderr.strip().splitlines()[-1:] if o.stderr.strip() else [""]
                verdict = "ok  " if o.ok else "BROKE"
                print(f"   {verdict} {o.probe.name}: rc={o.rc} {'; '.join(o.why)} | {tail[0][:160]}")
    held = sum(o.ok for o in outcomes)
    print(f"{held} of {len(outcomes)} probes hold the contract")
    return 0 if held == len(outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())

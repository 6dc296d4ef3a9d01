"""Behaviour fingerprint: fixed computations whose outputs a refactor must not change, to the bit.

Run: ``python bench/fingerprint.py BEFORE.npz`` on the old tree, ``python bench/fingerprint.py
AFTER.npz`` on the new one, then ``python bench/fingerprint.py --compare BEFORE.npz AFTER.npz``
(prints IDENTICAL, or every array that differs and by how much; exit status 1 then).

What it records (about 30 s): ``learn`` with every method and both discrete encodings (the
model file's JSON hashed, ``fit_seconds`` left out), each model's rollout and start-phase
inference, and ten MuJoCo sessions (agent-sync at 0.5x, 1x, with autonomy from half-way and
with the filter clock; human-sync; autonomous, rhythmic and discrete; human-only, human-sync
and agent-sync with the reactive operator): every recorded array and the metrics JSON. Issue
12's redesign was checked with it after every commit. If an API it calls is renamed, change
only the call sites (the same computations, arguments and keys).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

import teleprim
from teleprim.data.synth import synthesize
from teleprim.learning.reproduce import infer_start_phase
from teleprim.sim.operators import ReactiveOperator, ReplayOperator, Subject
from teleprim.sim.session import run_session


def _reactive(data, model):
    return ReactiveOperator(data.rig, model.names, Subject.draw(np.random.default_rng(4)))


def collect() -> dict[str, np.ndarray]:
    """Every recorded output, by key (``<case>/<what>``)."""
    data = synthesize(5, seed=0)
    demos = data.demos[:4]
    models = {
        "rh_em": teleprim.learn(demos, kind="rhythmic"),
        "di_em": teleprim.learn(demos, kind="discrete"),
        "di_em_enc": teleprim.learn(demos, kind="discrete", encoding="em"),
        "di_dtwgmr": teleprim.learn(demos, kind="discrete", method="dtw-gmr"),
        "rh_dtwdmp": teleprim.learn(demos, kind="rhythmic", method="dtw-dmp"),
    }
    out: dict[str, np.ndarray] = {}
    for name, m in models.items():
        d = m.to_dict()
        d.get("training", {}).pop("fit_seconds", None)  # a timing, not behaviour
        text = json.dumps(d, sort_keys=True, default=str)
        out[f"{name}/json_sha"] = np.array(hashlib.sha256(text.encode()).hexdigest())
        r = m.reproduce()
        out[f"{name}/rollout_X"] = np.asarray(r.X)
        out[f"{name}/rollout_s"] = np.asarray(r.s)
        out[f"{name}/start_phase"] = np.array(infer_start_phase(m, np.asarray(demos[1].X[0], float)))
    rh, di, op_demo = models["rh_em"], models["di_em"], data.demos[4]
    runs = {  # model, mode, operator, operator axes, autonomous_after, agent options
        "as_y1": (rh, "agent-sync", lambda: ReplayOperator(op_demo, 1.0), ("y",), None, {}),
        "as_xy05": (rh, "agent-sync", lambda: ReplayOperator(op_demo, 0.5), ("x", "y"), None, {}),
        "as_y1_auto": (rh, "agent-sync", lambda: ReplayOperator(op_demo, 1.0), ("y",), 0.5, {}),
        "as_filter": (rh, "agent-sync", lambda: ReplayOperator(op_demo, 2.0), ("y",), None,
                      {"estimator": "filter"}),
        "hs_y2": (rh, "human-sync", lambda: ReplayOperator(op_demo, 2.0), ("y",), None, {}),
        "auto": (rh, "autonomous", lambda: None, ("y",), None, {}),
        "auto_di": (di, "autonomous", lambda: None, ("y",), None, {}),
        "ho_react": (rh, "human-only", lambda: _reactive(data, rh), ("y",), None, {}),
        "hs_react": (rh, "human-sync", lambda: _reactive(data, rh), ("y",), None, {}),
        "as_react": (rh, "agent-sync", lambda: _reactive(data, rh), ("y",), None, {}),
    }
    for name, (m, mode, make, axes, auto, opts) in runs.items():
        r = run_session(m, mode, data.rig, make(), axes, autonomous_after=auto, seed=4,
                        max_time=12.0, agent_options=opts or None)
        for key in ("t", "s", "X", "v_operator", "v_agent", "force", "autonomous"):
            out[f"{name}/{key}"] = np.asarray(getattr(r, key))
        out[f"{name}/metrics"] = np.array(json.dumps(r.metrics(), sort_keys=True, default=str))
    return out


def _difference(x: np.ndarray, y: np.ndarray) -> str | None:
    """What differs between two recorded arrays, or None if they are the same to the bit."""
    if x.dtype.kind in "US" or y.dtype.kind in "US":
        return None if str(x) == str(y) else f"before {str(x)[:400]}\n  after  {str(y)[:400]}"
    if x.shape != y.shape:
        return f"shape {x.shape} vs {y.shape}"
    if np.array_equal(x, y, equal_nan=True):
        return None
    return f"max abs difference {np.nanmax(np.abs(x.astype(float) - y.astype(float))):.3g} (not bit-identical)"


def compare(a_path: str, b_path: str) -> int:
    """Print every key that differs between two fingerprints; 1 if any does, else 0."""
    a, b = np.load(a_path, allow_pickle=False), np.load(b_path, allow_pickle=False)
    bad = 0
    for k in sorted(set(a.files) | set(b.files)):
        if k not in a.files or k not in b.files:
            why: str | None = f"only in {'the second' if k in b.files else 'the first'}"
        else:
            why = _difference(a[k], b[k])
        if why is not None:
            print(f"DIFF {k}: {why}")
            bad += 1
    print("IDENTICAL" if not bad else f"{bad} differences")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Behaviour fingerprint: record, or compare two records.")
    parser.add_argument("output", nargs="?", help="record the fingerprint into this .npz file")
    parser.add_argument("--compare", nargs=2, metavar=("BEFORE.npz", "AFTER.npz"),
                        help="print every array that differs; exit status 1 if any does")
    args = parser.parse_args(argv)
    if (args.output is None) == (args.compare is None):
        parser.error("give either OUTPUT.npz or --compare BEFORE.npz AFTER.npz")
    if args.compare:
        return compare(*args.compare)
    np.savez(args.output, **collect())
    print("wrote", args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())

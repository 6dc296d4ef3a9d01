"""Run each case's replay in human-only mode (the operator's recording on every axis, through
the rig): can the recording itself, at that speed, insert every hole?"""
import sys, json
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
from concurrent.futures import ProcessPoolExecutor
import numpy as np
import sharing_quality as sq
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session

def job(a):
    setting, seed = a
    ds, model, op, prog = sq.make_case_data(setting, seed)
    out = []
    for speed in (0.5, 1.0, 2.0):
        r = run_session(model, "human-only", ds.rig, ReplayOperator(op, speed), ("x", "y", "z"))
        m = r.metrics()
        out.append((setting, seed, speed, m["holes_inserted"], m["collisions"], bool(m["success"])))
    return out

if __name__ == "__main__":
    settings = sys.argv[1].split(","); seeds = sq.seeds_arg(sys.argv[2])
    jobs = [(s, sq.SETTINGS[s]["seed0"] + k) for s in settings for k in seeds]
    rows = []
    with ProcessPoolExecutor(2) as p:
        for res in p.map(job, jobs):
            for r in res:
                rows.append(r); print(*r, flush=True)
    json.dump(rows, open(sys.argv[3], "w"))

"""For human-only replays that miss a hole: was the slave laterally over the hole (then its y,
the operator's own axis in every case, did not get deep: the rig's limit), or not?"""
import sys
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
from concurrent.futures import ProcessPoolExecutor
import numpy as np
import sharing_quality as sq
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session

def job(a):
    setting, seed, speed = a
    ds, model, op, prog = sq.make_case_data(setting, seed)
    rig = ds.rig
    r = run_session(model, "human-only", rig, ReplayOperator(op, speed), ("x", "y", "z"))
    m = r.metrics()
    names = list(r.names); ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    out = []
    for h, (hx, hz) in enumerate(np.asarray(rig.holes)):
        if h in m["holes_inserted"]:
            continue
        lat = np.hypot(r.X[:, ix] - hx, r.X[:, iz] - hz)
        al = lat < rig.hole_radius - rig.peg_radius
        miny_al = float(r.X[al, iy].min()) if al.any() else None
        # the recording itself: how deep it goes over this hole
        rl = np.hypot(op.X[:, ix] - hx, op.X[:, iz] - hz) < rig.hole_radius - rig.peg_radius
        rec = float(op.X[rl, iy].min()) if rl.any() else None
        out.append((h, miny_al, rec, float(lat.min())))
    return setting, seed, speed, m["holes_inserted"], out

if __name__ == "__main__":
    jobs = [tuple([s, int(k), float(v)]) for s, k, v in (a.split(":") for a in sys.argv[1:])]
    with ProcessPoolExecutor(2) as p:
        for res in p.map(job, jobs):
            print(res[:4], [(h, None if a is None else round(a, 1), None if b is None else round(b, 1), round(c, 1)) for h, a, b, c in res[4]], flush=True)

import sys, json
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[4] / 'bench')); sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
import sharing_quality as Q
import away_lib as F
from concurrent.futures import ProcessPoolExecutor
orig_make = Q.make_case_data
def make(setting, seed):
    ds, model, op, prog = orig_make(setting, seed)
    F.STATE["rig"] = ds.rig
    return ds, model, op, prog
def job(j):
    F.install(); Q.make_case_data = make
    return Q.run_seed(j)
if __name__ == "__main__":
    settings = sys.argv[1].split(","); seeds = Q.seeds_arg(sys.argv[2]); out = sys.argv[3]
    jobs = [(s, Q.SETTINGS[s]["seed0"] + k, {"bores": None}, "estimator", "replay", 0.0) for s in settings for k in seeds]
    rows = []
    with ProcessPoolExecutor(2) as p:
        for res in p.map(job, jobs):
            rows += res
            for r in res:
                if not r["success"]: print(r["setting"], r["seed"], r["axes"], r["speed"], r["auto"], r["holes"], r["collisions"], "FAIL", flush=True)
    for s in settings:
        sel = [r for r in rows if r["setting"] == s]
        print(s, sum(r["success"] for r in sel), "/", len(sel))
    json.dump(rows, open(out, "w"))

import sys, json; sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
import sharing_quality as Q
from concurrent.futures import ProcessPoolExecutor
opts = json.loads(sys.argv[1]); jobs = [(s, int(k), opts, 'estimator', 'replay', 0.0) for s, k in (a.split(':') for a in sys.argv[2:])]
with ProcessPoolExecutor(2) as p:
    for job, rows in zip(jobs, p.map(Q.run_seed, jobs)):
        print(job[0], job[1], ' '.join(f"{r['axes']}x{r['speed']:g}{'a' if r['auto'] else ''}:{'ok' if r['success'] else 'F'+str(len(r['holes']))+'/'+str(r['collisions'])}" for r in rows), flush=True)

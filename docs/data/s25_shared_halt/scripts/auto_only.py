"""bench/sharing_quality.py's y x1 auto@0.5 case alone, over settings and seeds (offsets); optional 'giveup'.
Each row also gets the run's duration and whether it ran to max_time."""
import sys, json
from concurrent.futures import ProcessPoolExecutor
sys.path.insert(0, '/work/main/bench'); sys.path.insert(0, '/work/s25')
if 'giveup' in sys.argv:
    import giveup_lib  # noqa
import sharing_quality as Q
Q.CASES = (Q.CASES[3],)
_rs = Q.run_session
LAST = {}
def rs(*a, **k):
    r = _rs(*a, **k)
    LAST['T'] = float(r.t[-1]); LAST['halted'] = None
    return r
Q.run_session = rs
def job(j):
    rows = Q.run_seed(j)
    for r in rows:
        r['T'] = LAST['T']
    return rows
if __name__ == '__main__':
    settings, out = sys.argv[1].split(','), sys.argv[3]
    seeds = [k for part in sys.argv[2].split('+') for k in Q.seeds_arg(part)]
    jobs = [(s, Q.SETTINGS[s]['seed0'] + k, {}, 'estimator', 'replay', 0.0) for s in settings for k in seeds]
    with ProcessPoolExecutor(2) as ex:
        rows = [r for rs_ in ex.map(job, jobs) for r in rs_]
    json.dump(rows, open(out, 'w'))
    from collections import Counter
    c = Counter(r['setting'] for r in rows if r['success']); n = Counter(r['setting'] for r in rows)
    print(out, {k: f"{c[k]}/{n[k]}" for k in n})
    for r in rows:
        if not r['success']:
            print(r['setting'], r['seed'], r['holes'], r['collisions'], 'T', round(r['T'], 1), 'learned_ratio', round(r['learned_ratio'], 2))

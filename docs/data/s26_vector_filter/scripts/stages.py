# Run from a tree's src on PYTHONPATH; calls.pkl is record.py's output. Works on main before
# stop 26 too (its stages take no work space).
import pickle, time, numpy as np
from teleprim.numerics.compiled import filter_shift, filter_mix, filter_evidence, filter_weigh, filter_finish
d = pickle.load(open('calls.pkl', 'rb'))
t, terms, calls = d['tables'], d['terms'], d['calls']
(shifts, diffusion, switch, pause_in, pause_out, resume, circular, mean, var, slope, paces, duration,
 pos_noise2, vel_floor2, vel_rel2, nu, weight, measured, band_vel2, band_deviation, velocity_lag) = t
G, R = calls[0][0].shape
moved = np.empty((G, R)); out = np.empty((G, R)); ev = np.empty((G, R)); import teleprim.numerics.compiled as C; work = C.filter_work(G, R) if hasattr(C, 'filter_work') else None
W = () if work is None else (work,)
res = {}
for rep in range(5):
    tt = dict(shift=0, mix=0, ev=0, weigh=0, finish=0)
    for b, x, v, uv, ue, ref in calls:
        c0 = time.perf_counter(); filter_shift(b, shifts, circular, moved, 0, R)
        c1 = time.perf_counter(); filter_mix(moved, diffusion, switch, pause_in, pause_out, resume, circular, out, 0, G)
        c2 = time.perf_counter(); top = filter_evidence(mean, nu, weight, *terms, x, v, uv, ev, 0, G, -np.inf, vel_rel2, measured, paces, band_vel2, band_deviation, *W)
        c3 = time.perf_counter(); tot = filter_weigh(out, ev, top, 0, G, 0.0, *W)
        c4 = time.perf_counter(); filter_finish(out, ev, tot)
        c5 = time.perf_counter()
        for k, a, z in (("shift", c0, c1), ("mix", c1, c2), ("ev", c2, c3), ("weigh", c3, c4), ("finish", c4, c5)):
            tt[k] += z - a
    for k in tt:
        res[k] = min(res.get(k, 1e9), tt[k] / len(calls) * 1e6)
print({k: round(v, 1) for k, v in res.items()}, "sum", round(sum(res.values()), 1))
# distribution of ev - top
fr = []
for b, x, v, uv, ue, ref in calls[::50]:
    top = filter_evidence(mean, nu, weight, *terms, x, v, uv, ev, 0, G, -np.inf, vel_rel2, measured, paces, band_vel2, band_deviation, *W)
    z = ev - top
    fr.append(((z < -745).mean(), ((z >= -745) & (z < -708)).mean(), (z < -50).mean()))
print("below -745, subnormal band, below -50:", np.mean(fr, axis=0))

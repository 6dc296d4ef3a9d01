import time, numpy as np
from teleprim import learn
from teleprim.data.synth import synthesize
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session
import teleprim.sharing.phase_filter as PF
from teleprim.numerics.compiled import phase_filter_step, filter_terms
cap = []
orig = PF.phase_filter_step
def wrapped(b, t, terms, xd, v, uv, ue, out):
    cap.append((b.copy(), t, terms, xd.copy(), None if v is None else np.array(v, copy=True), uv, ue))
    orig(b, t, terms, xd, v, uv, ue, out)
PF.phase_filter_step = wrapped
ds = synthesize(5, seed=0)
model = learn(ds.demos[:4], kind="rhythmic")
op = ds.demos[4]
duration = op.t[-1] - op.t[0]
r = run_session(model, "agent-sync", ds.rig, ReplayOperator(op, duration / 20.0), ("y",))
t = cap[0][1]; terms = cap[0][2]
mean, var = t[7], t[8]; pos_noise2 = t[12]
fr = []
for b, tt, te, xd, v, uv, ue in cap[::10]:
    vp = var + pos_noise2[:, None]
    dx = xd[:, None] - mean
    fr.append((dx*dx >= vp).mean())
print("cells with scale 1:", np.mean(fr))
out = np.empty_like(cap[0][0])
best = []
for rep in range(5):
    c0 = time.perf_counter()
    for b, tt, te, xd, v, uv, ue in cap:
        phase_filter_step(b, tt, te, xd, v if v is not None else xd, uv, ue, out)
    best.append((time.perf_counter() - c0) / len(cap))
print(f"kernel {min(best)*1e6:.1f} us per update ({len(cap)} updates)")
from teleprim.numerics.compiled import filter_shift, filter_mix, filter_evidence, filter_weigh, filter_finish
(shifts, diffusion, switch, pause_in, pause_out, resume, circular, mean, var, slope, paces, duration,
 pos_noise2, vel_floor2, vel_rel2, nu, weight, measured, band_vel2, band_deviation, velocity_lag) = t
G, R = cap[0][0].shape
moved = np.empty((G, R)); ev = np.empty((G, R))
T = {k: [] for k in "shift mix evidence weigh finish".split()}
for rep in range(3):
    acc = dict.fromkeys(T, 0.0)
    for b, tt, te, xd, v, uv, ue in cap:
        c0 = time.perf_counter(); filter_shift(b, shifts, circular, moved, 0, R); c1 = time.perf_counter()
        filter_mix(moved, diffusion, switch, pause_in, pause_out, resume, circular, out, 0, G); c2 = time.perf_counter()
        top = filter_evidence(mean, nu, weight, *te, xd, v, uv, ev, 0, G, -np.inf, vel_rel2, measured, paces, band_vel2, band_deviation); c3 = time.perf_counter()
        tot = filter_weigh(out, ev, top, 0, G, 0.0); c4 = time.perf_counter()
        filter_finish(out, ev, tot); c5 = time.perf_counter()
        for k, a, z in (("shift", c0, c1), ("mix", c1, c2), ("evidence", c2, c3), ("weigh", c3, c4), ("finish", c4, c5)):
            acc[k] += z - a
    for k in T: T[k].append(acc[k] / len(cap) * 1e6)
print(" ".join(f"{k} {min(v):.1f}" for k, v in T.items()), "us (each incl. ~0.3 us dispatch)")

"""Per demo of data set GEN: its estimated progress at the lift out of hole 3 (y crossing levels after the bottom) and z there."""
import sys, numpy as np
from teleprim.data.synth import synthesize
from teleprim.evaluation.study import learn_dataset
from teleprim.learning.phases import demo_progress, model_progress
gen = int(sys.argv[1]); u0, u1 = float(sys.argv[2]), float(sys.argv[3])
model, info = learn_dataset(gen)
data = synthesize(5, seed=gen)
tr = model.training
for j in range(4):
    tj = np.asarray(tr.recorded("times")[j], float)
    u = model_progress(model, demo_progress(model, j)) % 1.0
    d = data.demos[j]
    y = np.interp(tj, d.t, d.X[:, 1]); z = np.interp(tj, d.t, d.X[:, 2])
    sel = np.flatnonzero((u > u0) & (u < u1))
    if sel.size == 0:
        print(j, "no samples"); continue
    # the lift: first y crossing of -5, 5, 20 after the min within the window
    i_min = sel[np.argmin(y[sel])]
    out = []
    for lev in (-10, -5, 0, 10, 20):
        after = [i for i in sel if i > i_min and y[i] >= lev]
        if after:
            i = after[0]; out.append(f"y>={lev}: u {u[i]:.3f} z {z[i]:.1f}")
    print(j, f"bottom u {u[i_min]:.3f} y {y[i_min]:.1f}", " | ".join(out))
print("lift durations (s) from y>=-10 to y>=20, and progress covered:")
for j in range(4):
    tj = np.asarray(tr.recorded("times")[j], float)
    u = model_progress(model, demo_progress(model, j)) % 1.0
    d = data.demos[j]
    y = np.interp(tj, d.t, d.X[:, 1])
    sel = np.flatnonzero((u > u0) & (u < u1))
    i_min = sel[np.argmin(y[sel])]
    a = next(i for i in sel if i > i_min and y[i] >= -10); b = next(i for i in sel if i > i_min and y[i] >= 20)
    print(j, round(tj[b] - tj[a], 3), "s;", round(u[b] - u[a], 4), "of a cycle; learned pace would take", round((u[b]-u[a]) * model.phase.duration, 3), "s")

"""The operator's own y at 2x: the deepest an ideal follower limited to the rig's 250 mm/s
gets in each of the recording's bore visits (the upper bound on any slave's y)."""
import sys
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
import numpy as np
import sharing_quality as sq

def visits(setting, seed, speed, limit=250.0, dt=1e-3):
    ds, model, op, prog = sq.make_case_data(setting, seed)
    iy = list(op.names).index("y")
    t = np.arange(0, (op.t[-1] - op.t[0]) / speed, dt)
    y = np.interp(t * speed, op.t - op.t[0], op.X[:, iy])
    f = np.empty_like(y); f[0] = y[0]
    for k in range(1, y.size):
        f[k] = f[k-1] + np.clip(y[k] - f[k-1], -limit*dt, limit*dt)
    below = y < 0  # the recording's bore visits: y below the plate's surface (0)
    edges = np.flatnonzero(np.diff(below.astype(int)))
    starts = edges[::2] + 1 if below[0] == False else np.r_[0, edges[1::2] + 1]
    res = []
    k = 0
    while k < y.size:
        if below[k]:
            j = k
            while j < y.size and below[j]: j += 1
            res.append((round(float(y[k:j].min()), 1), round(float(f[k:j].min()), 1), round((j-k)*dt, 3)))
            k = j
        else:
            k += 1
    return res

for a in sys.argv[1:]:
    s, k, v = a.split(":")
    print(s, k, v, visits(s, int(k), float(v)))

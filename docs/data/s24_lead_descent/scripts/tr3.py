"""hard 343 y x1: the filter's estimate, its progress marginal's top modes, the lead target and the gate cap per update."""
import sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import sharing_quality as Q
from teleprim.sim.session import run_session
sys.path.insert(0, "/work/s24"); import leadwin_lib
from teleprim.sharing import clock as C
setting, seed, case = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
t0, t1 = float(sys.argv[4]), float(sys.argv[5])
ds, model, op, prog = Q.make_case_data(setting, seed)
axes, speed, auto = Q.CASES[case]
operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
oracle = Q.oracle_for(ds, model, op, prog, sp)
log = []
orig = C.ClockEstimator._end_updates
def hook(self, state, position):
    out = orig(self, state, position)
    f = self.filter
    b = f.state.belief
    m = b.sum(1)
    G = m.size
    top = np.argsort(m)[::-1]
    modes = []
    for g in top:
        if all(min(abs(g - h), G - abs(g - h)) > 15 for h in modes):
            modes.append(g)
        if len(modes) == 3: break
    log.append((self._time, self.state.s / (2*np.pi), out / (2*np.pi), [(g / G, m[g] / m.max()) for g in modes],
                f.state.cap, None if self._target is None else self._target / (2*np.pi), position[1], f.state.rate if hasattr(f.state, 'rate') else None,
                float((b.sum(0) * f.paces).sum()) if hasattr(f, 'paces') else None))
    return out
C.ClockEstimator._end_updates = hook
r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto)
print(r.metrics()['holes_inserted'], r.metrics()['collisions'])
for (t, est, out, modes, cap, tgt, y, rate, pace) in log:
    if t0 <= t <= t1:
        tr = oracle.truth(np.array([t]))[0] / (2*np.pi)
        print(f"t {t:5.2f} true {tr:.3f} est {est:.3f} out {out:.3f} cap {cap if cap is None else round(cap,3)} tgt {tgt if tgt is None else round(tgt % 1,3)} y {y:6.1f} pace {pace:.2f} modes " +
              " ".join(f"{u:.3f}({w:.2f})" for u, w in modes))

import sys; sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
import numpy as np, sharing_quality as Q
from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.agents import AgentSynchronized
for seed in map(int, sys.argv[1:]):
    ds, model, op, prog = Q.make_case_data('hard', seed)
    c = ClockEstimator(model, [1], **AgentSynchronized.CLOCK_DEFAULTS)
    x0 = op.X[0]
    s0 = c.start(x0)
    u = model.phase.progress_samples(1300); s = model.phase.from_progress(u)
    ll = c.start_dofs.log_likelihood_pruned(x0, s)
    top = np.argsort(-ll)[:1]
    near = u < 0.25
    best_early = u[near][np.argmax(ll[near][:int(near.sum()*0.4)])] if True else None
    k = np.flatnonzero(u < 0.06); j = np.flatnonzero((u >= 0.06) & (u < 0.25))
    print(seed, 'x0', np.round(x0,1), 'start u', round(s0/(2*np.pi),3), 'best ll', round(ll.max(),1),
          'best in [0,0.06)', round(u[k][np.argmax(ll[k])],3), round(ll[k].max(),1),
          'best in [0.06,0.25)', round(u[j][np.argmax(ll[j])],3), round(ll[j].max(),1),
          'model mean at 0', np.round(c.operator.__class__ and [0],1))

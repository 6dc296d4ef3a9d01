import sys
import numpy as np
from teleprim.evaluation.study import learn_dataset
from teleprim.sharing.clock import PhaseLikelihood, start_clock
for gen in [int(a) for a in sys.argv[1:]]:
    m,_=learn_dataset(gen)
    plain = PhaseLikelihood(m, range(m.n_dofs))
    noisy = PhaseLikelihood(m, range(m.n_dofs), position_noise=0.2 * plain.spread)
    x = np.asarray(m.start)
    a = start_clock(plain, m.phase, x) / 2 / np.pi; b = start_clock(noisy, m.phase, x) / 2 / np.pi
    print(gen, "plain", round(a, 3), "noisy", round(b, 3), flush=True)

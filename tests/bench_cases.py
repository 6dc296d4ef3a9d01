"""``bench/sharing_quality.py``'s ``held`` and ``hard`` cases, built for the tests as the bench
builds them (the bench is a script, not a module the tests import)."""

from __future__ import annotations

import numpy as np
import pytest

#: bench/sharing_quality.py's ``held`` setting: the generator's constants for the draw.
HELD = {"DURATION_RANGE": (6.5, 30.0), "HESITATION_RANGE": (1.0, 2.8), "TREND": 1.5,
        "SEGMENT_FACTOR_RANGE": (0.5, 2.0)}


def held_case(seed: int):
    """The rig, the model of 4 demos and the held-out fifth at its own pace, carrying 20 %
    higher: ``bench/sharing_quality.py``'s held case of generator seed ``seed`` (bench seed
    ``seed - 100``)."""
    import teleprim
    from teleprim.data import synth
    from teleprim.data.demos import Demo

    with pytest.MonkeyPatch.context() as mp:  # the generator's constants for this draw only
        for name, value in HELD.items():
            mp.setattr(synth, name, value)
        ds = synth.synthesize(5, seed=seed, rate=60.0)
    model = teleprim.learn(ds.demos[:4], kind="rhythmic")
    op = ds.demos[4]
    X = op.X.copy()
    X[:, 1] = np.where(X[:, 1] > 0, X[:, 1] * 1.2, X[:, 1])
    return ds.rig, model, Demo(t=op.t - op.t[0], X=X, names=op.names, source=op.source)


def hard_case(seed: int):
    """The rig, the model of 4 hard demos and the operator's own hard draw (another stream of
    the seed, no missed attempts) at its own pace: ``bench/sharing_quality.py``'s hard case of
    generator seed ``seed`` (bench seed ``seed - 200``)."""
    import teleprim
    from teleprim.data import synth_hard
    from teleprim.data.demos import Demo

    ds = synth_hard.synthesize_hard(4, seed=seed, rate=100.0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(synth_hard, "P_MISS", 0.0)
        op = synth_hard.synthesize_hard(1, seed=seed + 10_000, rate=100.0).demos[0]
    model = teleprim.learn(ds.demos, kind="rhythmic")
    return ds.rig, model, Demo(t=op.t - op.t[0], X=op.X, names=op.names, source=op.source)

"""Constants shared by the numeric code: one definition each, imported everywhere.

Plain Python floats, so that numba kernels freeze them as compile-time constants and numpy
code uses the same double.
"""

from __future__ import annotations

import math

#: One period of a circular dimension (a rhythmic phase), radians.
TWO_PI = 2.0 * math.pi
#: ``log(2 pi)``, the Gaussian normaliser's constant per dimension.
LOG_2PI = math.log(TWO_PI)

#: EM: log-density margin below the best component under which a (sample, component) pair
#: is skipped by the pruned E-step (its share of the sample's likelihood is below e^-30).
PRUNE_MARGIN = 30.0
#: GMR at a point: components whose bound lies this far below a reached log-weight are
#: skipped (their weights are below e^-40 of the largest).
GMR_PRUNE = 40.0
#: The clock's likelihood: components whose best value in the window lies this far below a
#: value the mixture reaches there are skipped (they change it by less than e^-30).
PRUNE_NATS = 30.0
#: Error bound of the coarse pass of the clock's coarse-to-fine window search, in nats.
COARSE_NATS = 0.05

__all__ = ["COARSE_NATS", "GMR_PRUNE", "LOG_2PI", "PRUNE_MARGIN", "PRUNE_NATS", "TWO_PI"]

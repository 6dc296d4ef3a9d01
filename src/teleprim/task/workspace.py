"""The box a commanded robot must stay in: one rule for every live loop that moves one.

``teleprim serve --ros2`` zeroes a command's axis that would carry the robot out of it, and
the browser console does the same to its simulated slave, so that a person cannot drive the
peg off the plate and out of the page's views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teleprim.errors import ArgumentError
from teleprim.task.rig import Rig


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box the robot must stay in, model units.

    Attributes
    ----------
    lo, hi : array, shape (n_dofs,)
        Its faces; ``-inf``/``inf`` where an axis is not bounded.
    """

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def from_bounds(cls, bounds: Sequence[float], scale: float = 1.0) -> Workspace:
        """The box ``X0,Y0,Z0,X1,Y1,Z1`` (metres) in model units (``scale`` per metre)."""
        b = np.asarray(bounds, dtype=float)
        if b.shape != (6,) or not np.all(np.isfinite(b)) or not np.all(b[:3] < b[3:]):
            raise ArgumentError(f"workspace must be 6 finite numbers X0,Y0,Z0,X1,Y1,Z1 with X0 < X1, Y0 < Y1, "
                                f"Z0 < Z1, got {list(bounds)}", parameter="workspace")
        return cls(b[:3] * scale, b[3:] * scale)

    @classmethod
    def from_rig(cls, rig: Rig, names: Sequence[str]) -> Workspace:
        """The rig's box: the holes' extent in the plane, widened by half of it (at least
        four hole radii) on each side; along the insertion axis from the holes' bottom up
        to the plate plus that extent."""
        holes = np.asarray(rig.holes, dtype=float)
        span = float(np.max(holes.max(axis=0) - holes.min(axis=0))) if len(holes) > 1 else 0.0
        margin = max(0.5 * span, 4.0 * rig.hole_radius)
        return cls.around_holes(rig, names, margin, span + margin)

    @classmethod
    def around_holes(cls, rig: Rig, names: Sequence[str], margin: float, height: float) -> Workspace:
        """The holes' extent in the plane widened by ``margin`` on each side; along the
        insertion axis from the holes' bottom up to ``height`` above the plate. Axes of
        ``names`` that are neither are unbounded."""
        holes = np.asarray(rig.holes, dtype=float)
        lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
        for k, axis in enumerate(rig.plane_axes):
            i = list(names).index(axis)
            lo[i], hi[i] = holes[:, k].min() - margin, holes[:, k].max() + margin
        i = list(names).index(rig.insert_axis)
        lo[i], hi[i] = rig.plate_height - rig.hole_depth, rig.plate_height + height
        return cls(lo, hi)

    def clip(self, position: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """``velocity`` with every axis zeroed whose step of ``dt`` would cross a face
        outward (an axis already outside may still move back in), array shape (n_dofs,)."""
        nxt = position + velocity * dt
        out = ((nxt > self.hi) & (velocity > 0)) | ((nxt < self.lo) & (velocity < 0))
        return np.where(out, 0.0, velocity)

    def to_dict(self) -> dict[str, list[float]]:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

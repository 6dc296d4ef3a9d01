"""The turn gate as it was written in Python (stops 15-26), the reference of the compiled gate
(:mod:`teleprim.numerics.compiled_filter`): its methods verbatim, on a state of Zigzag objects,
over a production gate's tables (``tests/test_compiled_filter.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleprim.sharing.phase_filter import TurnGate, Zigzag


class ReferenceGate:
    """:class:`~teleprim.sharing.phase_filter.TurnGate`'s methods in Python over ``gate``'s tables."""

    def __init__(self, gate: TurnGate) -> None:
        self.circular, self.follow, self.after_descent = gate.circular, gate.follow, gate.after_descent
        self.floor, self.reach, self.withdrawal = gate.floor, gate.reach, gate.withdrawal
        self.band, self.rising, self.grid = gate.band, gate.rising, gate.grid
        self.gated, self.confirmed, self.entered = gate.gated, gate.confirmed, gate.entered

    def new_state(self, u: float | None) -> GateState:
        """A gate's state with the clock at ``u`` (None: not started): no operator turns, none taken."""
        D = len(self.gated)
        return GateState(seen=[Zigzag(b) for b in self.band], taken=[-1] * D, owed=[0] * D, owed_at=[np.inf] * D,
                         passed_u=u, floor=None)

    def observe(self, st: GateState, x: np.ndarray, v: np.ndarray | None = None) -> None:
        """One operator position (shape (D,)) on its axes, and its velocity (None: unknown)."""
        st.velocity = None if v is None else np.array(v, dtype=float)
        for d, z in enumerate(st.seen):
            n = len(z.turns)
            z.observe(float(x[d]))
            if len(z.turns) > n and z.turns[-1] > 0 and st.owed[d] > 0 and self._own_turn(z, d, len(z.turns) - 1):
                st.taken[d] = len(z.turns) - 1  # the rise a bottom already passed was waiting for
                st.owed[d] -= 1

    def _ahead(self, d: int, u0: float, u1: float, closed: bool):
        """Gated turns of axis ``d`` at progress ``u0 <= p < u1`` (``closed``: ``<= u1``;
        unwrapped), in order: ``(p, sign, where the path has risen the band, its index, where it
        came within the band above it)``."""
        pos, sg = self.gated[d]
        conf = self.confirmed[d]
        if pos.size == 0 or u1 < u0:
            return
        n = float(np.floor(u0)) if self.circular else 0.0
        while n <= u1:
            for k in range(pos.size):
                p = float(pos[k]) + n
                if u0 <= p and (p <= u1 if closed else p < u1):
                    yield p, int(sg[k]), float(conf[k]) + n, k, float(self.entered[d][k]) + n
            if not self.circular:
                return
            n += 1.0

    def next_bottom(self, d: int, u: float, within: float) -> float | None:
        """Progress (unwrapped) of axis ``d``'s first gated bottom at ``u`` or after it, up to
        ``u + within``; None if there is none."""
        for p, _sign, _conf, _k, _entered in self._ahead(d, u, u + within, closed=True):
            return p
        return None

    def _follow(self, st: GateState, d: int, u: float) -> float:
        """``follow``: the furthest the clock may go on axis ``d``'s withdrawal it is on (inf: none)."""
        z = st.seen[d]
        if not z.turns or z.turns[-1] < 0 or st.taken[d] != len(z.turns) - 1:
            return np.inf  # no rise of the operator's own now, or not the one the clock's bottom took
        pos = self.gated[d][0]
        du = self.grid[1] - self.grid[0]
        for k in range(pos.size):
            p = float(pos[k]) + (np.floor(u - float(pos[k])) if self.circular else 0.0)  # the copy at or before u
            if p <= u < p + (self.withdrawal[d][k].size - 1) * du:
                return self._up_to(st, d, k, p)
        return np.inf

    def _up_to(self, st: GateState, d: int, k: int, p: float) -> float:
        """Where on the withdrawal from gated bottom ``k`` of axis ``d`` (at ``p``) the path has risen
        as far as the operator from its low (its current run's start to its highest), while the
        operator is rising (inf once it is not: at its carry the gate lets the clock go)."""
        run = self.withdrawal[d][k]
        v = st.velocity
        if v is None or not v[d] > self.rising[d]:
            return np.inf
        z = st.seen[d]
        rise = z.ext - z.start
        if rise >= self.reach * self.band[d]:
            return np.inf  # risen out of the hole's part of the withdrawal: let it go
        b = int(np.searchsorted(run, rise))  # the first bin where the path has risen that far
        return p + min(b, run.size - 1) * (self.grid[1] - self.grid[0])

    def _own_turn(self, z: Zigzag, d: int, j: int) -> bool:
        """Whether the operator's turn ``j`` on axis ``d`` (its zigzag ``z``) may be taken by a
        gated bottom: any, or with ``after_descent`` not the first when it began more than the
        band above the path's highest gated bottom (:class:`Zigzag`'s first run begins at the
        lowest value seen before it, where the operator started, not at a low of its own)."""
        if not self.after_descent or j > 0:
            return True
        return bool(z.first <= self.floor[d] + self.band[d])

    def _take(self, st: GateState, d: int, sign: int, after: int) -> int:
        """Index of the operator's first turn of ``sign`` on axis ``d`` after ``after`` that
        :meth:`_own_turn` allows, or -1."""
        turns = st.seen[d].turns
        for j in range(after + 1, len(turns)):
            if turns[j] == sign and self._own_turn(st.seen[d], d, j):
                return j
        return -1

    def advance(self, st: GateState, u: float) -> None:
        """The clock is at ``u``: each gated turn it passed (``passed_u <= p < u``) since the last
        call takes its operator turn (a clock held at a turn has not passed it)."""
        if st.passed_u is not None and u > st.passed_u:
            for d in range(len(self.gated)):
                for _p, sign, conf, _k, entered in self._ahead(d, st.passed_u, u, closed=False):
                    j = self._take(st, d, sign, st.taken[d])
                    if j >= 0:
                        st.taken[d] = j
                    else:  # passed while the operator was rising (not yet the band): its rise is owed
                        st.owed[d] += 1
                        st.owed_at[d] = conf
                    # The floor (stop 30): where the path came within the band above the bottom.
                    st.floor = entered if st.floor is None else max(st.floor, entered)
        st.passed_u = u if st.passed_u is None else max(st.passed_u, u)

    def cap(self, st: GateState, u: float, reach: float) -> float:
        """The furthest the clock may go from ``u`` (at most ``u + reach``): the extremum of the
        first gated turn ahead that has no operator turn left to take. An operator rising on the
        axis now (velocity above ``rising``), its rise not yet the band, lets the clock on to
        where the path has risen the band, and no further until the operator has too."""
        cap = u + reach
        v = st.velocity
        for d in range(len(self.gated)):
            if st.owed[d] > 0:  # passed rising: no further than the path's own rise of the band
                cap = min(cap, st.owed_at[d])
                continue
            if self.follow:
                cap = min(cap, self._follow(st, d, u))
            taken = st.taken[d]
            free = v is not None and bool(v[d] > self.rising[d])
            for p, sign, conf, k, _entered in self._ahead(d, u, u + reach, closed=True):
                j = self._take(st, d, sign, taken)
                if j < 0:
                    cap = min(cap, conf if free else p)
                    break
                if self.follow and j == len(st.seen[d].turns) - 1:  # the operator's rise now: follow it
                    cap = min(cap, self._up_to(st, d, k, p))
                    break
                taken = j
        return max(cap, u)


@dataclass
class GateState:
    """The turn gate's state (:class:`TurnGate`), part of :class:`FilterState`.

    Attributes
    ----------
    seen : list of Zigzag
        The operator's turns on each axis.
    taken : list of int
        Per axis, the operator turn the last gated turn the clock passed took (-1: none).
    owed, owed_at : list
        Per axis, gated turns the clock passed while the operator was rising (its rise not yet
        the band), and where the path has risen the band after the last of them.
    passed_u : float or None
        The clock up to which the gated turns are accounted for.
    floor : float or None
        Where the path came within the band above the last gated bottom the clock passed.
    velocity : array or None
        The operator's last velocity on its axes.
    """

    seen: list
    taken: list
    owed: list
    owed_at: list
    passed_u: float | None
    floor: float | None = None
    velocity: np.ndarray | None = None



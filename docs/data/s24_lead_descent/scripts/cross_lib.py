"""Prototype: the agent's forcing terms also conditioned on the operator's axes (the joint
GMM's cross-axis covariances), as a correction to the per-DOF field:
F_d += E[F_d | x_d^c, x_op^c, s] - E[F_d | x_d^c, xbar_op(s), s], the operator's position
clipped into its band (BAND sd). Python motion step; no compiled cycles."""
import math, os
import numpy as np
from teleprim.sharing import agents as A
from teleprim.numerics.compiled import forcing_point, dmp_step
from teleprim.numerics.stacked import StackedRegressor
from teleprim.learning.reproduce import BAND

CLIP = float(os.environ.get("CROSS_BAND", str(BAND)))
SCALE = float(os.environ.get("CROSS_SCALE", "1.0"))

def _cross(self):
    c = getattr(self, "_cross_reg", None)
    if c is None:
        m = self.model; lay = m.layout
        ops = list(self.operator_dofs)
        ag = [d for d in range(m.n_dofs) if d not in ops]
        gmms = [m.gmm.marginal([lay["forcing"][d], lay["position"][d]] + [lay["position"][o] for o in ops] + [lay["phase"]]) for d in ag]
        n_in = 1 + len(ops) + 1
        c = self._cross_reg = (StackedRegressor(gmms, list(range(1, n_in + 1)), [0]), ag, ops)
    return c

def _step_compiled(self, position, dt, driven):
    if self._kernel is None:
        self._kernel = True
        self._limit = (np.zeros(self.model.n_dofs) if self.velocity_limit is None else np.ascontiguousarray(self.velocity_limit))
        self._cmd = np.zeros(self.model.n_dofs)
    if dt != self._dt:
        self._integ = self._integrator(dt); self._dt = dt
    integ = self._integ
    D = self.model.n_dofs
    follow = self._none if self.autonomous else self._follow
    x, v, last = self.x, self.v, self._last
    dt_tau = dt * self.tau
    for d in range(D):
        if follow[d]:
            v[d] = (position[d] - last[d]) / dt_tau
            x[d] = position[d]
    last[:] = position
    f_goal, f_scale, f_amp, model_goal = self._frame_tables
    xm = model_goal + (x - f_goal) / f_scale
    s = float(self.s)
    F = np.empty(D)
    forcing_point(xm, s, self._field.args, F)
    if not self.autonomous and self._has_follow:
        reg, ag, ops = _cross(self)
        env = self.model.envelope_regressor
        sin = np.full((1, D, 1), s)
        xbar, var = env.predict_point(sin)
        xbar, sd = xbar[0], np.sqrt(var[0])
        xc = np.clip(xm, xbar - BAND * sd, xbar + BAND * sd)
        xo = np.clip(xm, xbar - CLIP * sd, xbar + CLIP * sd)
        n = len(ag)
        I = np.empty((2, n, 2 + len(ops)))
        for i, d in enumerate(ag):
            I[:, i, 0] = xc[d]
            I[0, i, 1:1 + len(ops)] = xo[ops]
            I[1, i, 1:1 + len(ops)] = xbar[ops]
            I[:, i, -1] = s
        mean, _ = reg.predict_point(I)
        for i, d in enumerate(ag):
            F[d] += SCALE * (mean[0, i] - mean[1, i])
    m = self.model
    xn, vn = np.empty(D), np.empty(D)
    finite = dmp_step(x, v, F, f_goal, f_amp, integ.phi_flat, integ._k, xn, vn)
    lead_max = 0.0
    limit = self._limit; gain = self.tracking_gain; tau = self.tau; cmd = self._cmd
    for d in range(D):
        if not driven[d]:
            cmd[d] = 0.0; continue
        if finite:
            x[d], v[d] = xn[d], vn[d]
        lead = x[d] - position[d]
        c = tau * v[d] + gain * lead
        if not math.isfinite(c): c = 0.0
        if limit[d] > 0: c = min(max(c, -limit[d]), limit[d])
        cmd[d] = c
        if math.isfinite(lead): lead_max = max(lead_max, abs(lead))
    return lead_max

A._Agent._step_compiled = _step_compiled
A.AgentSynchronized.compiled_cycles = lambda self, dt: None
A.HumanSynchronized.compiled_cycles = lambda self, dt: None

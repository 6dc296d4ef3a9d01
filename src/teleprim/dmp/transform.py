"""The DMP transformation system (Eq. 1) and forcing terms from demonstrations (Eq. 2).

Eq. 1 (per DOF, all DOFs share one clock):

    dv/dt = tau * alpha_x * (beta_x * (g - x) - v) + tau * a * F(s)
    dx/dt = tau * v

critically damped with ``beta_x = alpha_x / 4``. Functions are pure and vectorised over DOFs.
"""

from __future__ import annotations

import functools

import numpy as np

from teleprim.numerics.compiled import dmp_step
from teleprim.numerics.series import interp_columns, savgol_filter

ALPHA_X = 100.0
BETA_X = ALPHA_X / 4.0  # critical damping
_F64 = np.dtype(np.float64)


def forcing_terms(
    x: np.ndarray,
    xd: np.ndarray,
    xdd: np.ndarray,
    goal: np.ndarray,
    amplitude: np.ndarray,
    tau: float = 1.0,
    alpha_x: float = ALPHA_X,
    beta_x: float = BETA_X,
) -> np.ndarray:
    """Forcing terms that make Eq. 1 reproduce a demonstration (Eq. 2).

    With ``v = xd / tau`` and ``dv/dt = xdd / tau``:
    ``F = (dv/dt) / (tau a) - alpha_x (beta_x (g - x) - v) / a``.

    Parameters
    ----------
    x, xd, xdd : array, shape (n_samples, n_dofs)
        Positions and their first and second time derivatives.
    goal, amplitude : array, shape (n_dofs,)

    Returns
    -------
    F : array, shape (n_samples, n_dofs)
    """
    v = xd / tau
    vd = xdd / tau
    return vd / (tau * amplitude) - alpha_x * (beta_x * (goal - x) - v) / amplitude


def acceleration(
    x: np.ndarray,
    v: np.ndarray,
    F: np.ndarray,
    goal: np.ndarray,
    amplitude: np.ndarray,
    tau: float = 1.0,
    alpha_x: float = ALPHA_X,
    beta_x: float = BETA_X,
) -> np.ndarray:
    """``dv/dt`` of Eq. 1, broadcasting over leading dims."""
    return tau * alpha_x * (beta_x * (goal - x) - v) + tau * amplitude * F


@functools.lru_cache(maxsize=64)
def _transition(alpha_x: float, beta_x: float, tau: float, dt: float) -> np.ndarray:
    """``expm(A dt)`` of :class:`DmpIntegrator`, kept per settings: a pure function of the four
    floats (the same bits), and scipy's ``expm`` of this 2 x 2 matrix costs ~8 ms of CPU here,
    0.4 us a cycle of a simulated 20 s session, which makes a new integrator per session."""
    from scipy.linalg import expm

    A = np.array([[0.0, tau], [-tau * alpha_x * beta_x, -tau * alpha_x]])
    phi = expm(A * dt)
    phi.setflags(write=False)
    return phi


class DmpIntegrator:
    """Exact discretisation of Eq. 1 with the forcing term held over each step.

    With ``F`` constant over a step, Eq. 1 is linear with equilibrium
    ``x* = g + a F / (alpha_x beta_x)``; the deviation ``[x - x*, v]`` evolves by the matrix
    exponential of the system matrix. The step is exact for that input and stable for any
    ``dt`` and ``tau``, unlike explicit Euler, whose limit a stiff ``alpha_x`` and a fast
    ``tau`` reach at ordinary control rates. The step is the compiled kernel
    :func:`teleprim.numerics.compiled.dmp_step`, which the agents' control step runs too.

    Parameters
    ----------
    alpha_x, beta_x, tau, dt : float
    """

    def __init__(self, alpha_x: float, beta_x: float, tau: float, dt: float) -> None:
        self.alpha_x, self.beta_x, self.tau, self.dt = alpha_x, beta_x, tau, dt
        self.phi = _transition(float(alpha_x), float(beta_x), float(tau), float(dt)).copy()
        self.phi_flat = np.ascontiguousarray(self.phi.ravel())
        self._k = 1.0 / (alpha_x * beta_x)

    def step(self, x: np.ndarray, v: np.ndarray, F: np.ndarray, goal: np.ndarray,
             amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """New ``(x, v)`` after ``dt``.

        Parameters
        ----------
        x, v, F, goal, amplitude : array, shape (n_dofs,)
            Or anything that broadcasts to a common shape.

        Returns
        -------
        x, v : array, shape (n_dofs,) (the common shape)
        """
        args: tuple[np.ndarray, ...] = (x, v, F, goal, amplitude)
        if not all(type(a) is np.ndarray and a.dtype == _F64 and a.ndim == 1 and a.shape == x.shape
                   for a in args):
            shape = np.broadcast_shapes(*(np.shape(a) for a in args))
            args = tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape)).reshape(-1)
                         for a in args)
            x_new, v_new = np.empty(args[0].size), np.empty(args[0].size)
            dmp_step(*args, self.phi_flat, self._k, x_new, v_new)
            return x_new.reshape(shape), v_new.reshape(shape)
        x_new, v_new = np.empty(x.shape[0]), np.empty(x.shape[0])
        dmp_step(*args, self.phi_flat, self._k, x_new, v_new)
        return x_new, v_new


def smooth_derivatives(
    t: np.ndarray, X: np.ndarray, window: float = 0.15, polyorder: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed positions, velocities and accelerations of a noisy recording.

    The recording is first interpolated onto a uniform grid at its median rate, because
    Savitzky–Golay filtering assumes equal spacing; double finite differences would amplify
    the sensor noise by ``1/dt^2``.

    Parameters
    ----------
    t : array, shape (n_samples,)
    X : array, shape (n_samples, n_dofs)
    window : float
        Filter window in seconds (at least ``polyorder + 2`` samples are used).

    Returns
    -------
    x, xd, xdd : array, shape (n_samples, n_dofs)
        Evaluated at the original times ``t``.
    """
    dt = float(np.median(np.diff(t)))
    m = max(round((t[-1] - t[0]) / dt) + 1, 2)
    tu = np.linspace(t[0], t[-1], m)
    dtu = (t[-1] - t[0]) / (m - 1)
    Xu = interp_columns(tu, t, X)
    win = round(window / dtu) | 1  # odd
    win = max(win, polyorder + 2 + (polyorder + 2 + 1) % 2)
    win = min(win, m if m % 2 else m - 1)
    if win <= polyorder:
        # Too few samples to smooth: plain gradients.
        xd = np.gradient(Xu, dtu, axis=0)
        xdd = np.gradient(xd, dtu, axis=0)
        xs = Xu
    else:
        xs = savgol_filter(Xu, win, polyorder, deriv=0, axis=0, mode="interp")
        xd = savgol_filter(Xu, win, polyorder, deriv=1, delta=dtu, axis=0, mode="interp")
        xdd = savgol_filter(Xu, win, polyorder, deriv=2, delta=dtu, axis=0, mode="interp")
    return interp_columns(t, tu, xs), interp_columns(t, tu, xd), interp_columns(t, tu, xdd)

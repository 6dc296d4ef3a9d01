"""Several Gaussian mixture regressions of equal shape, evaluated together.

A DMP has one regression per DOF (its forcing term given its position and the phase); the
control loop needs all of them every step. Stacking the per-DOF parameters into arrays lets
one set of numpy calls serve every DOF (:meth:`StackedRegressor.predict`, for batches and as
the reference) and one kernel call serve a point (:meth:`StackedRegressor.predict_point`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import logsumexp

from teleprim.numerics.compiled import GmrTables, gmr_point, plain
from teleprim.numerics.constants import LOG_2PI
from teleprim.numerics.gmm import GMM, wrap_angle, wrap_phase


class StackedRegressor:
    """GMR of ``out_idx`` given ``in_idx`` for each of several GMMs over the same dims.

    Parameters
    ----------
    gmms : sequence of GMM
        One per stack entry, each with the same number of components and dimensions.
    in_idx, out_idx : sequence of int
        Input and output dims within each GMM.
    """

    def __init__(self, gmms: Sequence[GMM], in_idx: Sequence[int], out_idx: Sequence[int]) -> None:
        conds = [g.conditioner(in_idx, out_idx) for g in gmms]
        self.log_priors = np.stack([c.log_priors for c in conds])  # (D, K)
        self.mean_in = np.stack([c.mean_in for c in conds])  # (D, K, I)
        self.mean_out = np.stack([c.mean_out for c in conds])  # (D, K, O)
        self.prec_chol_in = np.stack([c.prec_chol_in for c in conds])  # (D, K, I, I)
        self.gain = np.stack([c.gain for c in conds])  # (D, K, O, I)
        self.cond_var = np.stack([np.diagonal(c.cond_cov, axis1=1, axis2=2) for c in conds])  # (D, K, O)
        self.circ_in = conds[0].circ_in
        self.circ_out = conds[0].circ_out
        n_in = self.mean_in.shape[-1]
        self._log_norm = (
            np.log(np.diagonal(self.prec_chol_in, axis1=2, axis2=3)).sum(-1)
            - 0.5 * n_in * LOG_2PI
        )  # (D, K)
        self._log_const = self._log_norm + self.log_priors  # (D, K)
        # Variance of the last input per component (the phase, for the kernel's bound).
        prec = np.einsum("dkij,dklj->dkil", self.prec_chol_in, self.prec_chol_in)  # P P^T
        self._var_last = np.linalg.inv(prec)[..., -1, -1]
        self._tables: GmrTables | None = None
        self._args: tuple | None = None  # plain(tables), the kernel's argument

    @property
    def n_stack(self) -> int:
        return int(self.mean_in.shape[0])

    def log_weights(self, Xin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior log-weights of the components and the inputs' deviations.

        Parameters
        ----------
        Xin : array, shape (D, N, I)

        Returns
        -------
        log_w : array, shape (D, N, K)
        diff : array, shape (D, K, N, I)
        """
        diff = Xin[:, None, :, :] - self.mean_in[:, :, None, :]
        if self.circ_in.any():
            diff[..., self.circ_in] = wrap_angle(diff[..., self.circ_in])
        y = np.einsum("dkni,dkij->dknj", diff, self.prec_chol_in)
        lg = self._log_norm[:, :, None] - 0.5 * np.einsum("dknj,dknj->dkn", y, y)
        lg = np.swapaxes(lg, 1, 2) + self.log_priors[:, None, :]
        return lg - logsumexp(lg, axis=2, keepdims=True), diff

    def predict_point(self, xin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` at a few rows per stack entry, for one non-circular output, by the
        compiled kernel :func:`teleprim.numerics.compiled.gmr_point` (a control loop asks for
        one row per cycle; :meth:`predict` is its batched reference).

        Parameters
        ----------
        xin : array, shape (P, D, I)

        Returns
        -------
        mean, var : array, shape (P, D)
        """
        mean = np.empty(xin.shape[:2])
        var = np.empty(xin.shape[:2])
        if self._args is None:
            self._args = plain(self.tables())
        gmr_point(np.ascontiguousarray(xin, dtype=float), self._args, mean, var)
        return mean, var

    def tables(self) -> GmrTables:
        """The arrays :func:`teleprim.numerics.compiled.gmr_point` takes (one non-circular output)."""
        if self._tables is None:
            if self.mean_out.shape[-1] != 1 or self.circ_out.any():
                raise ValueError("the compiled kernel serves one non-circular output")
            self._tables = GmrTables(
                np.ascontiguousarray(self._log_const), np.ascontiguousarray(self.mean_in),
                np.ascontiguousarray(self.prec_chol_in), np.ascontiguousarray(self.mean_out[..., 0]),
                np.ascontiguousarray(self.gain[..., 0, :]), np.ascontiguousarray(self.cond_var[..., 0]),
                np.ascontiguousarray(self.circ_in, dtype=np.bool_),
                np.ascontiguousarray(self._var_last))
        return self._tables

    def predict(self, Xin: np.ndarray, return_var: bool = False):
        """Conditional means (and variances) for each stack entry and input row.

        Parameters
        ----------
        Xin : array, shape (D, N, I)

        Returns
        -------
        mean : array, shape (D, N, O)
        var : array, shape (D, N, O), only with ``return_var``
            Law of total variance over the components.
        """
        log_w, diff = self.log_weights(Xin)
        w = np.exp(log_w)  # (D, N, K)
        cm = self.mean_out[:, :, None, :] + np.einsum("dkoi,dkni->dkno", self.gain, diff)
        mean = np.einsum("dnk,dkno->dno", w, cm)
        if self.circ_out.any():
            ang = cm[..., self.circ_out]
            c = np.einsum("dnk,dkno->dno", w, np.cos(ang))
            s = np.einsum("dnk,dkno->dno", w, np.sin(ang))
            mean[..., self.circ_out] = wrap_phase(np.arctan2(s, c))
        if not return_var:
            return mean
        second = np.einsum("dnk,dko->dno", w, self.cond_var) + np.einsum("dnk,dkno->dno", w, cm * cm)
        var = np.maximum(second - mean * mean, 0.0)
        return mean, var

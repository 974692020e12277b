"""Least squares on a basis matrix, with closed-form leave-one-out errors.

Errors are relative to the empirical variance of the data (ddof = 1), so 0 is
exact and 1 is no better than the mean (see :mod:`lvuq.uq.pce`).
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["fit_ols", "loo_error", "relative_error"]

log = logging.getLogger(__name__)


def relative_error(y: np.ndarray, yhat: np.ndarray) -> np.ndarray:
    """Variance-normalised mean squared error mean((y - yhat)^2) / var(y, ddof=1), per column."""
    y = np.asarray(y, dtype=float)
    if y.shape[0] < 2:
        return np.full(y.shape[1:], np.nan)
    var = np.var(y, axis=0, ddof=1)
    return np.mean((y - yhat) ** 2, axis=0) / np.where(var > 0, var, np.nan)


def loo_error(y: np.ndarray, yhat: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Closed-form relative LOO error from the hat-matrix diagonal h (n,), per column."""
    y = np.asarray(y, dtype=float)
    one_minus_h = 1.0 - np.asarray(h)
    if y.shape[0] < 2 or np.min(one_minus_h) < 1e-10:
        return np.full(y.shape[1:], np.nan)
    res = (y - yhat) / (one_minus_h if y.ndim == 1 else one_minus_h[:, None])
    var = np.var(y, axis=0, ddof=1)
    return np.mean(res**2, axis=0) / np.where(var > 0, var, np.nan)


def fit_ols(psi: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares on the basis matrix with its hat-matrix diagonal.

    Parameters
    ----------
    psi
        Basis matrix (n, M), n >= M.
    y
        Data (n,) or (n, q) (several right-hand sides share one QR).

    Returns
    -------
    coefficients (M,) or (M, q), and loo_error () or (q,).
    """
    from scipy.linalg import qr, solve_triangular

    q, r = qr(psi, mode="economic")
    diag = np.abs(np.diag(r))
    if diag.size and diag.min() < 1e-12 * diag.max():
        log.warning("ill-conditioned basis matrix (%d x %d); using the pseudo-inverse",
                    *psi.shape)
        coef, *_ = np.linalg.lstsq(psi, y, rcond=None)
        u, s, _ = np.linalg.svd(psi, full_matrices=False)
        u = u[:, s > 1e-12 * s.max()]
        h = np.sum(u**2, axis=1)
    else:
        coef = solve_triangular(r, q.T @ y)
        h = np.sum(q**2, axis=1)
    return coef, loo_error(y, psi @ coef, h)

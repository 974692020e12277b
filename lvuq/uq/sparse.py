"""Sparse PCE regression: orthogonal matching pursuit (OMP) and least-angle regression (LAR).

Both methods only decide the order in which basis terms enter (the constant
term always does); every prefix of that order is refitted by least squares
with an incremental Gram-Schmidt QR, and the prefix with the smallest
*corrected* leave-one-out error (Chapelle / Blatman-Sudret factor) is kept:
the plain LOO error is biased low after a greedy selection.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from lvuq.uq.regression import fit_ols

__all__ = ["SPARSE_METHODS", "fit_sparse"]

log = logging.getLogger(__name__)

SPARSE_METHODS = ("omp", "lars")


def _lar_order(psi: np.ndarray, y: np.ndarray, k_max: int) -> list[int]:
    """Order in which least-angle regression activates the columns 1..M-1 of psi
    (column 0, the constant, is always in); columns centred and normalised."""
    from scipy.linalg import cho_solve, solve_triangular

    x = psi[:, 1:] - psi[:, 1:].mean(axis=0)
    norms = np.linalg.norm(x, axis=0)
    norms[norms == 0] = np.inf
    x = x / norms
    r = y - y.mean()
    p = x.shape[1]
    active: list[int] = []
    inactive = np.ones(p, dtype=bool)
    chol = np.zeros((0, 0))
    mu = np.zeros_like(r)
    tol = 1e-12 * max(1.0, float(np.linalg.norm(r)))
    c = x.T @ r
    j = int(np.argmax(np.abs(c)))
    u = a_vec = aa = None
    while len(active) < min(k_max, p) and np.max(np.abs(c), initial=0.0) > tol:
        g = x[:, active].T @ x[:, j]
        l12 = solve_triangular(chol, g, lower=True) if active else np.zeros(0)
        d2 = x[:, j] @ x[:, j] - l12 @ l12  # 1, or 0 for a constant column
        inactive[j] = False
        if d2 > 1e-10:  # otherwise collinear with the active set: never use it
            chol = np.block([[chol, np.zeros((len(active), 1))],
                             [l12[None, :], np.full((1, 1), np.sqrt(d2))]])
            active.append(j)
            s = np.sign(c[active])
            g_inv_s = cho_solve((chol, True), s)  # G_A^-1 s; signed Gram: S G_A^-1 S 1
            aa = 1.0 / math.sqrt(float(s @ g_inv_s))
            u = x[:, active] @ (aa * g_inv_s)  # equiangular unit vector
            a_vec = x.T @ u
        if u is None or not inactive.any():
            if u is None and inactive.any():
                j = int(np.argmax(np.where(inactive, np.abs(c), -1.0)))
                continue
            break
        j, gamma = _next_lar(c, a_vec, float(np.max(np.abs(c[active]))), aa, inactive)
        if j is None:
            break
        mu = mu + gamma * u
        c = x.T @ (r - mu)
    return [j + 1 for j in active]


def _next_lar(c, a_vec, cmax, aa, inactive):
    """Next LAR variable and step length gamma (Efron et al. 2004, eq. 2.13)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        g1 = (cmax - c) / (aa - a_vec)
        g2 = (cmax + c) / (aa + a_vec)
    g1[~(g1 > 1e-14)] = np.inf
    g2[~(g2 > 1e-14)] = np.inf
    g = np.minimum(g1, g2)
    g[~inactive] = np.inf
    j = int(np.argmin(g))
    if not np.isfinite(g[j]):
        return None, 0.0
    return j, float(g[j])


def fit_sparse(psi: np.ndarray, y: np.ndarray, method: str = "omp",
               patience: int = 20) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Sparse least squares: terms ordered by OMP or LARS, prefix chosen by corrected LOO.

    Every prefix of the term order is refitted by least squares (incremental
    Gram-Schmidt QR, O(n k) per term); the prefix with the smallest corrected
    LOO error  loo_k * T_k,  T_k = n / (n - k) * (1 + tr((Psi_k^T Psi_k / n)^-1) / n)
    (Chapelle et al. 2002, as in Blatman & Sudret 2011) is kept: the plain LOO
    error of a greedily selected set is biased low.

    Parameters
    ----------
    psi
        Basis matrix (n, M); column 0 must be the constant term (always kept).
        n may be smaller than M.
    y
        Data (n,).
    method
        ``"omp"`` or ``"lars"``.
    patience
        OMP only: stop once the corrected LOO has not improved for
        max(patience, k_best) terms, k_best the best count so far. Both stop
        when the fit is exact or k = n - 2.

    Returns
    -------
    selected term indices (k,) sorted, their coefficients (k,), the LOO error
    of the refit, the corrected LOO error.
    """
    if method not in SPARSE_METHODS:
        raise ValueError(f"sparse method {method!r}; allowed: {', '.join(SPARSE_METHODS)}")
    n, m = psi.shape
    y = np.asarray(y, dtype=float)
    k_max = min(m, n - 2)
    if k_max < 1:
        raise ValueError(f"sparse fit needs at least 3 samples, got {n}")
    var = np.var(y, ddof=1)
    order = [0] + _lar_order(psi, y, k_max - 1) if method == "lars" else None
    colnorm = np.linalg.norm(psi, axis=0)
    colnorm[colnorm == 0] = np.inf
    qmat = np.empty((n, k_max))
    rinv = np.zeros((k_max, k_max))
    tr_rinv2 = 0.0
    chosen: list[int] = []
    used = np.zeros(m, dtype=bool)
    r = y.copy()
    h = np.zeros(n)
    best = (np.inf, 0)
    step = 0
    while len(chosen) < k_max:
        if method == "lars":
            if step >= len(order):
                break
            j = order[step]
        elif not chosen:
            j = 0
        else:
            score = np.abs(psi.T @ r) / colnorm
            score[used] = -1.0
            j = int(np.argmax(score))
        step += 1
        used[j] = True
        k = len(chosen)
        v = psi[:, j].copy()
        rcol = np.zeros(k)
        for _ in range(2):  # classical Gram-Schmidt, twice
            proj = qmat[:, :k].T @ v
            v -= qmat[:, :k] @ proj
            rcol += proj
        nv = np.linalg.norm(v)
        if nv < 1e-10 * max(np.linalg.norm(psi[:, j]), 1e-300):
            continue
        v /= nv
        qmat[:, k] = v
        w = rinv[:k, :k] @ rcol
        rinv[:k, k] = -w / nv
        rinv[k, k] = 1.0 / nv
        tr_rinv2 += (w @ w + 1.0) / nv**2
        chosen.append(j)
        r -= (v @ r) * v
        h += v**2
        if np.min(1.0 - h) < 1e-10:
            break
        kk = len(chosen)
        loo = float(np.mean((r / (1.0 - h)) ** 2) / var) if var > 0 else 0.0
        corrected = loo * n / (n - kk) * (1.0 + tr_rinv2)  # tr(C^-1)/n = ||R^-1||_F^2
        if corrected < best[0] * (1 - 1e-9):
            best = (corrected, kk)
        if r @ r <= 1e-24 * max(y @ y, 1e-300):
            break
        if method == "omp" and kk - best[1] > max(patience, best[1]):
            break
    sel = np.array(chosen[: best[1]], dtype=np.int64)
    coef, loo = fit_ols(psi[:, sel], y)
    perm = np.argsort(sel)
    return sel[perm], coef[perm], float(loo), float(best[0])

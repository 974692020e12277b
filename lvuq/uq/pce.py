"""Polynomial chaos expansions on the orthonormal basis of the inputs.

The basis is that of ``chaospy.generate_expansion(order, joint, normed=True)``
for a joint distribution of independent inputs: products of univariate
orthonormal polynomials, one factor per input, with the multi-indices of
``numpoly.glexindex`` (graded, reverse lexicographic, total degree <= N) in
chaospy's order. The univariate polynomials are evaluated here with numpy
from chaospy's three-term recurrence coefficients (``chaospy.stieltjes``):

    sqrt(B_{k+1}) p_{k+1}(x) = (x - A_k) p_k(x) - sqrt(B_k) p_{k-1}(x),
    p_0 = 1, p_{-1} = 0,

which is equal to chaospy's expansion (tested) but much faster than
evaluating numpoly polynomials and stable at high order.

Coefficients come from least squares (point collocation) with numpy on the
basis matrix Psi (n, M), so that the hat matrix H = Psi (Psi^T Psi)^-1 Psi^T
is available. Errors (both relative to the empirical variance of the data,
ddof = 1, so that 0 is exact and 1 is no better than the mean):

- ``loo_error``: mean_i ((y_i - yhat_i) / (1 - h_i))^2 / var(y) over the
  fitted samples, h_i = H_ii (closed-form leave-one-out, Blatman & Sudret);
  NaN when the fit interpolates (some h_i = 1, e.g. N_s = M).
- ``validation_error``: mean_j (y_j - s(x_j))^2 / var(y_val) over held-out
  samples j (a relative mean squared error; its square root is the relative
  RMS error); NaN when there are none.

Sparse regression (:func:`fit_sparse`) orders the terms by orthogonal
matching pursuit (OMP) or least-angle regression (LARS, Efron et al. 2004),
refits by least squares on every prefix of that order (hybrid LARS) and keeps
the prefix with the smallest LOO error.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

__all__ = [
    "Surrogate",
    "basis_matrix",
    "fit_ols",
    "fit_sparse",
    "fit_surrogate",
    "gauss_rule",
    "loo_error",
    "multi_indices",
    "n_terms",
    "recurrence_coefficients",
    "relative_error",
    "univariate_basis",
]

log = logging.getLogger(__name__)

SPARSE_METHODS = ("omp", "lars")


def n_terms(order: int, d: int) -> int:
    """Number of terms M = (N + d)! / (N! d!) of a total-degree-N expansion.

    >>> n_terms(3, 16)
    969
    """
    return math.comb(int(order) + int(d), int(d))


def multi_indices(order: int, d: int) -> np.ndarray:
    """Multi-indices (M, d) of total degree <= order, in chaospy's term order.

    >>> multi_indices(1, 2).tolist()
    [[0, 0], [0, 1], [1, 0]]
    """
    import numpoly

    idx = numpoly.glexindex(start=0, stop=int(order) + 1, dimensions=int(d),
                            graded=True, reverse=True)
    return np.asarray(idx, dtype=np.int64).reshape(-1, int(d))


def recurrence_coefficients(inputs: Sequence[Mapping], order: int) -> np.ndarray:
    """Three-term recurrence coefficients (2, d, order + 1) of the inputs' monic
    orthogonal polynomials: A_k = [0], B_k = [1] (B_0 = 1), from chaospy."""
    import chaospy

    from lvuq.sweep.distributions import make_distribution

    out = np.empty((2, len(inputs), int(order) + 1))
    for j, spec in enumerate(inputs):
        coeffs, _, _ = chaospy.stieltjes(int(order), make_distribution(spec))
        out[:, j, :] = np.asarray(coeffs).reshape(2, -1)[:, : int(order) + 1]
    return out


def univariate_basis(x: np.ndarray, rec: np.ndarray) -> np.ndarray:
    """Orthonormal univariate polynomials p_k(x_j), shape (d, K + 1, n).

    Parameters
    ----------
    x
        Input values (n, d).
    rec
        Recurrence coefficients (2, d, K + 1) from :func:`recurrence_coefficients`.
    """
    x = np.asarray(x, dtype=float)
    a, b = rec[0], rec[1]
    d, kp1 = a.shape
    p = np.empty((d, kp1, x.shape[0]))
    xt = x.T
    p[:, 0] = 1.0
    if kp1 > 1:
        p[:, 1] = (xt - a[:, 0:1]) / np.sqrt(b[:, 1:2])
    for k in range(1, kp1 - 1):
        p[:, k + 1] = ((xt - a[:, k:k + 1]) * p[:, k]
                       - np.sqrt(b[:, k:k + 1]) * p[:, k - 1]) / np.sqrt(b[:, k + 1:k + 2])
    return p


def basis_matrix(x: np.ndarray, alphas: np.ndarray, rec: np.ndarray) -> np.ndarray:
    """Basis matrix Psi (n, M), Psi[i, a] = prod_j p_{alpha[a, j]}(x[i, j]).

    Built term-major (M, n) and returned as its transpose (a Fortran-ordered
    view); each input multiplies only the terms in which it appears.
    """
    p = univariate_basis(x, rec)
    alphas = np.asarray(alphas, dtype=np.int64)
    psi_t = np.ones((alphas.shape[0], x.shape[0]))
    for j in range(alphas.shape[1]):
        terms = np.flatnonzero(alphas[:, j])
        if terms.size:
            psi_t[terms] *= p[j][alphas[terms, j]]
    return psi_t.T


def gauss_rule(rec: np.ndarray, n_points: Sequence[int]) -> tuple[list, list]:
    """Gauss nodes and weights per input (Golub-Welsch) from recurrence coefficients.

    Parameters
    ----------
    rec
        Recurrence coefficients (2, d, K + 1), K + 1 >= max(n_points).
    n_points
        Number of points per input (d,); exact for polynomials of degree
        <= 2 n_points[j] - 1 in input j.

    >>> from lvuq.sweep.analytic import sobol_g_inputs
    >>> t, w = gauss_rule(recurrence_coefficients(sobol_g_inputs(1), 2), [2])
    >>> t[0].round(4).tolist(), w[0].round(4).tolist()
    ([0.2113, 0.7887], [0.5, 0.5])
    """
    from scipy.linalg import eigh_tridiagonal

    nodes, weights = [], []
    for j, npt in enumerate(n_points):
        t, v = eigh_tridiagonal(rec[0, j, :npt], np.sqrt(rec[1, j, 1:npt]))
        nodes.append(t)
        weights.append(v[0] ** 2)
    return nodes, weights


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


@dataclass
class Surrogate:
    """A fitted PCE: y(x) = sum_a c_a Psi_a(x) on the inputs' orthonormal basis.

    Attributes
    ----------
    multi_indices
        (terms, d) int exponents, one row per coefficient.
    coefficients
        (terms,) float.
    inputs
        Input mappings (``lvuq.sweep.distributions``), in column order.
    order
        Total degree N of the candidate basis.
    n_samples
        Number of samples the fit used.
    errors
        ``{"loo_error": ..., "validation_error": ...}`` (see module docstring).
    method
        ``"ols"``, ``"omp"`` or ``"lars"``.
    """

    multi_indices: np.ndarray
    coefficients: np.ndarray
    inputs: list
    order: int
    n_samples: int
    errors: dict = field(default_factory=dict)
    method: str = "ols"

    def __post_init__(self):
        self.multi_indices = np.asarray(self.multi_indices, dtype=np.int64).reshape(
            -1, len(self.inputs))
        self.coefficients = np.asarray(self.coefficients, dtype=float).reshape(-1)
        self._rec = None

    @property
    def input_names(self) -> list[str]:
        return [s["name"] for s in self.inputs]

    def recurrence(self, order: int | None = None) -> np.ndarray:
        """Recurrence coefficients (2, d, K + 1), K = max(order, max exponent), cached."""
        need = max(int(self.multi_indices.max(initial=0)), int(order or 0))
        if self._rec is None or self._rec.shape[2] < need + 1:
            self._rec = recurrence_coefficients(self.inputs, need)
        return self._rec

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """Surrogate values (n,) at input values x (n, d)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        rec = self.recurrence()
        step = max(1, 2_000_000 // max(1, self.multi_indices.shape[0]))  # ~16 MB blocks
        out = np.empty(x.shape[0])
        for start in range(0, x.shape[0], step):
            block = x[start:start + step]
            out[start:start + step] = basis_matrix(block, self.multi_indices, rec) @ self.coefficients
        return out

    __call__ = evaluate

    @property
    def mean(self) -> float:
        """c_0, the coefficient of the constant term."""
        const = ~self.multi_indices.any(axis=1)
        return float(self.coefficients[const].sum())

    @property
    def variance(self) -> float:
        """Sum of the squared non-constant coefficients."""
        const = ~self.multi_indices.any(axis=1)
        return float(np.sum(self.coefficients[~const] ** 2))


def fit_surrogate(x: np.ndarray, y: np.ndarray, inputs: Sequence[Mapping], order: int,
                  method: str = "ols", x_val: np.ndarray | None = None,
                  y_val: np.ndarray | None = None) -> Surrogate:
    """Fit one QoI: basis of total degree ``order``, least squares or sparse.

    Parameters
    ----------
    x, y
        Collocation inputs (n, d) and values (n,).
    inputs
        Input mappings, in column order of x.
    order
        Total degree N.
    method
        ``"ols"`` (needs n >= M), ``"omp"`` or ``"lars"``.
    x_val, y_val
        Optional held-out samples for the validation error.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    y = np.asarray(y, dtype=float).reshape(-1)
    alphas = multi_indices(order, len(inputs))
    rec = recurrence_coefficients(inputs, order)
    psi = basis_matrix(x, alphas, rec)
    if method == "ols":
        if x.shape[0] < alphas.shape[0]:
            raise ValueError(f"least squares with {alphas.shape[0]} terms needs at least as "
                             f"many samples, got {x.shape[0]}")
        coef, loo = fit_ols(psi, y)
    else:
        sel, coef, loo, corrected = fit_sparse(psi, y, method)
        alphas = alphas[sel]
    s = Surrogate(alphas, coef, [dict(i) for i in inputs], int(order), int(x.shape[0]),
                  {"loo_error": float(loo), "validation_error": float("nan")}, method)
    if method != "ols":
        s.errors["loo_corrected"] = corrected
    s._rec = rec
    if x_val is not None and y_val is not None and len(y_val) >= 2:
        s.errors["validation_error"] = float(relative_error(np.asarray(y_val, float),
                                                            s.evaluate(x_val)))
    return s

"""Anisotropic ridge PCE: the posterior mean of a Gaussian prior on the coefficients, tuned by LOO.

Least squares needs N_s >= M samples and greedy sparse fits (OMP, LARS) pick
terms one by one from a large candidate basis; both extrapolate badly when
a high-degree term of an unimportant input slips in. Here every term of the
candidate basis is kept, with a prior that makes high degrees and
interactions cheap to leave out (Bayesian regression, a Gaussian process
whose kernel is the PCE basis):

    c_a ~ N(0, w_a),   w_a = prod_j g_j^alpha_aj * tau^(k_a - 1)   (a != 0),
    y_i = sum_a c_a Psi_a(x_i) + e_i,   e_i ~ N(0, lambda),

with k_a the number of inputs in term a, one decay g_j per input
(anisotropy: an input whose higher degrees do not pay gets a small g_j),
tau for interactions and the noise lambda, all relative to the standardised
data (mean 0, variance 1; the constant term has prior variance 1). The
coefficients are the posterior mean

    c = W Psi^T (Psi W Psi^T + lambda I)^-1 y      (an n x n system: any M),

and the d + 2 hyperparameters minimise the closed-form leave-one-out error
of that estimate, e_i = [A^-1 y]_i / [A^-1]_ii with A = Psi W Psi^T + lambda I
(generalised cross-validation of kernel ridge regression), by L-BFGS with
its analytic gradient. The LOO error of the tuned fit is biased low by the
tuning of d + 2 numbers; :func:`fit_ridge` also returns it times
n / (n - dof), dof = tr(H) the effective number of parameters, for a
selection by LOO.

On Model A (9 inputs) at 232 samples this halves to quarters the
validation errors of OMP / LARS on the same basis (README, issue 12).
"""

from __future__ import annotations

import logging
import math

import numpy as np

__all__ = ["fit_ridge"]

log = logging.getLogger(__name__)

#: Bounds of the log hyperparameters: log g_j, log tau, log lambda (standardised data).
_BOUNDS_G, _BOUNDS_TAU, _BOUNDS_LAMBDA = (-14.0, 0.0), (-7.0, 0.0), (-25.0, 0.0)
#: Starting point: g_j = 0.1, tau = 0.3, lambda = 1e-6.
_START = (math.log(0.1), math.log(0.3), math.log(1e-6))


def _prior(theta: np.ndarray, alphas: np.ndarray, k_minus_1: np.ndarray, const: np.ndarray) -> np.ndarray:
    d = alphas.shape[1]
    logw = alphas @ theta[:d] + theta[d] * k_minus_1
    return np.where(const, 1.0, np.exp(np.minimum(logw, 50.0)))


def _loo(theta, psi, yc, alphas, k_minus_1, const, grad=True):
    """log of the mean squared LOO residual of the posterior mean, and its gradient in theta."""
    n, d = psi.shape[0], alphas.shape[1]
    w = _prior(theta, alphas, k_minus_1, const)
    lam = math.exp(theta[d + 1])
    a_mat = (psi * w) @ psi.T
    a_mat[np.diag_indices(n)] += lam
    try:
        a_inv = np.linalg.inv(a_mat)
    except np.linalg.LinAlgError:
        return (1e3, np.zeros_like(theta)) if grad else 1e3
    a_inv = 0.5 * (a_inv + a_inv.T)
    coef = a_inv @ yc
    dia = np.diag(a_inv)
    if np.min(dia) <= 0:
        return (1e3, np.zeros_like(theta)) if grad else 1e3
    e = coef / dia
    loss = float(np.mean(e**2))
    if not np.isfinite(loss) or loss <= 0:
        return (1e3, np.zeros_like(theta)) if grad else 1e3
    if not grad:
        return math.log(loss)
    # d loss = <G, dA>,  G = (2/n) (A^-1 diag(u e) A^-1 - sym(b coef^T)),  u = e / diag(A^-1), b = A^-1 u
    u = e / dia
    b = a_inv @ u
    g_mat = (a_inv * (u * e)) @ a_inv - 0.5 * (np.outer(b, coef) + np.outer(coef, b))
    g_mat *= 2.0 / n
    s = np.einsum("ia,ia->a", psi, g_mat @ psi) * w  # s_a = w_a psi_a^T G psi_a
    s[const] = 0.0
    gr = np.empty_like(theta)
    gr[:d] = s @ alphas
    gr[d] = s @ k_minus_1
    gr[d + 1] = lam * float(np.trace(g_mat))
    return math.log(loss), gr / loss


def fit_ridge(psi: np.ndarray, y: np.ndarray, alphas: np.ndarray,
              maxiter: int = 200) -> tuple[np.ndarray, float, float, dict]:
    """Anisotropic ridge fit of one QoI on a basis matrix (see the module docstring).

    Parameters
    ----------
    psi
        Basis matrix (n, M) of the orthonormal basis; any M (n may be smaller).
    y
        Data (n,).
    alphas
        Multi-indices (M, d) of the columns of psi.
    maxiter
        L-BFGS iterations.

    Returns
    -------
    coefficients (M,), the relative LOO error of the tuned fit, the same times
    n / (n - dof), and the hyperparameters ``{"g": [...], "tau", "lambda", "dof"}``.

    >>> from lvuq.uq.pce import basis_matrix, multi_indices, recurrence_coefficients
    >>> inputs = [{"name": f"x{j}", "distribution": "uniform", "lower": -1.0, "upper": 1.0} for j in range(2)]
    >>> f = lambda x: np.exp(x[:, 0]) + 0.1 * x[:, 1]
    >>> x, x_test = np.random.default_rng(0).uniform(-1, 1, (30, 2)), np.random.default_rng(1).uniform(-1, 1, (200, 2))
    >>> a, rec = multi_indices(8, 2), recurrence_coefficients(inputs, 8)  # 45 terms, 30 samples
    >>> coef, loo, corrected, hyper = fit_ridge(basis_matrix(x, a, rec), f(x), a)
    >>> err = np.mean((basis_matrix(x_test, a, rec) @ coef - f(x_test)) ** 2) / np.var(f(x_test))
    >>> bool(err < 1e-6), bool(loo < 1e-6), hyper["g"][1] < hyper["g"][0]  # x1 enters linearly only
    (True, True, True)
    """
    from scipy.optimize import minimize

    psi = np.asarray(psi, dtype=float)
    y = np.asarray(y, dtype=float).reshape(-1)
    alphas = np.asarray(alphas, dtype=np.int64)
    n, d = psi.shape[0], alphas.shape[1]
    if n < 3:
        raise ValueError(f"ridge fit needs at least 3 samples, got {n}")
    mean, sd = float(np.mean(y)), float(np.std(y))
    if not sd > 0:
        coef = np.zeros(psi.shape[1])
        coef[~alphas.any(axis=1)] = mean
        return coef, 0.0, 0.0, {"g": [0.0] * d, "tau": 0.0, "lambda": 0.0, "dof": 1.0}
    yc = (y - mean) / sd
    af = alphas.astype(float)
    const = ~alphas.any(axis=1)
    k_minus_1 = np.maximum((alphas > 0).sum(axis=1) - 1, 0).astype(float)
    theta0 = np.r_[np.full(d, _START[0]), _START[1], _START[2]]
    bounds = [_BOUNDS_G] * d + [_BOUNDS_TAU, _BOUNDS_LAMBDA]
    res = minimize(_loo, theta0, args=(psi, yc, af, k_minus_1, const), jac=True, method="L-BFGS-B",
                   bounds=bounds, options={"maxiter": int(maxiter)})
    theta = res.x if _loo(res.x, psi, yc, af, k_minus_1, const, grad=False) <= \
        _loo(theta0, psi, yc, af, k_minus_1, const, grad=False) else theta0
    w = _prior(theta, af, k_minus_1, const)
    lam = math.exp(theta[d + 1])
    a_mat = (psi * w) @ psi.T
    a_mat[np.diag_indices(n)] += lam
    a_inv = np.linalg.inv(a_mat)
    a_inv = 0.5 * (a_inv + a_inv.T)
    dual = a_inv @ yc
    e = dual / np.diag(a_inv)
    var = float(np.var(yc, ddof=1))
    loo = float(np.mean(e**2) / var)
    dof = float(n - lam * np.trace(a_inv))  # tr(H), H = I - lambda A^-1
    corrected = loo * n / (n - dof) if n - dof > 1e-9 else math.inf
    coef = w * (psi.T @ dual) * sd
    coef[const] += mean
    hyper = {"g": [float(v) for v in np.exp(theta[:d])], "tau": float(math.exp(theta[d])),
             "lambda": float(lam), "dof": dof}
    return coef, loo, float(corrected), hyper

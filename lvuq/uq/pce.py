"""Polynomial chaos expansions on the orthonormal basis of the inputs.

The basis is that of ``chaospy.generate_expansion(order, joint, normed=True)``
for a joint distribution of independent inputs: products of univariate
orthonormal polynomials, one factor per input, with the multi-indices of
``numpoly.glexindex`` (graded, reverse lexicographic, total degree <= N) in
chaospy's order. The univariate polynomials are evaluated here with numpy
from the three-term recurrence coefficients of chaospy's ``stieltjes``, in
closed form (:func:`recurrence_coefficients`):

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

Sparse regression (:func:`lvuq.uq.sparse.fit_sparse`) orders the terms by orthogonal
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

from lvuq.uq.regression import fit_ols, relative_error
from lvuq.uq.sparse import fit_sparse

__all__ = [
    "Surrogate",
    "basis_matrix",
    "cached_recurrence",
    "collocation_count",
    "fit_surrogate",
    "gauss_rule",
    "hyperbolic_indices",
    "multi_indices",
    "n_terms",
    "recurrence_coefficients",
    "univariate_basis",
]

log = logging.getLogger(__name__)



def n_terms(order: int, d: int) -> int:
    """Number of terms M = (N + d)! / (N! d!) of a total-degree-N expansion.

    >>> n_terms(3, 16)
    969
    """
    return math.comb(int(order) + int(d), int(d))


def collocation_count(order: int, d: int, ratio: float) -> int:
    """Collocation samples N_s = ceil(ratio * M) of candidate (order, ratio) in d inputs.

    The design (how many samples a study draws) and the model selection (which
    nested samples a candidate uses) both count with this function.

    >>> collocation_count(2, 9, 1.5)
    83
    """
    return math.ceil(float(ratio) * n_terms(order, d) - 1e-9)


def multi_indices(order: int, d: int, q: float = 1.0) -> np.ndarray:
    """Multi-indices (M, d) of total degree <= order, in chaospy's term order.

    With ``q < 1`` the hyperbolic truncation (Blatman & Sudret 2011): only the
    indices with q-norm (sum_j alpha_j^q)^(1/q) <= order, which keeps every
    univariate degree up to ``order`` but fewer and lower interactions
    (:func:`hyperbolic_indices`; graded, then lexicographic).

    >>> multi_indices(1, 2).tolist()
    [[0, 0], [0, 1], [1, 0]]
    >>> len(multi_indices(4, 9)), len(multi_indices(4, 9, q=0.75)), len(multi_indices(4, 9, q=0.5))
    (715, 145, 73)
    """
    if float(q) < 1.0:
        return hyperbolic_indices(order, d, q)
    import numpoly

    idx = numpoly.glexindex(start=0, stop=int(order) + 1, dimensions=int(d),
                            graded=True, reverse=True)
    return np.asarray(idx, dtype=np.int64).reshape(-1, int(d))


def hyperbolic_indices(order: int, d: int, q: float, limit: int | None = None) -> np.ndarray | None:
    """Multi-indices with (sum_j alpha_j^q)^(1/q) <= order, enumerated directly (never the
    whole total-degree set); None when there are more than ``limit``.

    >>> hyperbolic_indices(3, 2, 0.5).tolist()
    [[0, 0], [0, 1], [1, 0], [0, 2], [2, 0], [0, 3], [3, 0]]
    >>> hyperbolic_indices(6, 27, 0.5, limit=100) is None
    True
    """
    budget = float(order) ** float(q) * (1 + 1e-12)
    powers = np.arange(int(order) + 1, dtype=float) ** float(q)
    out: list[tuple[int, ...]] = []
    cap = math.inf if limit is None else int(limit)

    def walk(j: int, left: float, prefix: tuple[int, ...]) -> bool:
        if j == d:
            out.append(prefix)
            return len(out) <= cap
        for a in range(int(order) + 1):
            if powers[a] > left:
                break
            if not walk(j + 1, left - powers[a], prefix + (a,)):
                return False
        return True

    if not walk(0, budget, ()):
        return None
    idx = np.asarray(out, dtype=np.int64).reshape(-1, int(d))
    # graded, then lexicographic (the last input varies fastest)
    keys = [idx[:, j] for j in reversed(range(d))] + [idx.sum(axis=1)]
    return idx[np.lexsort(keys)]


def recurrence_coefficients(inputs: Sequence[Mapping], order: int) -> np.ndarray:
    """Three-term recurrence coefficients (2, d, order + 1) of the inputs' monic
    orthogonal polynomials: A_k = [0], B_k = [1] (B_0 = 1).

    In closed form, as chaospy's ``stieltjes`` gives them for these
    distributions (equal to it to rounding, tested) without importing chaospy
    and scipy.stats (a second of CPU): Hermite for a normal input (A_k = mean,
    B_k = k std^2), Legendre for a uniform one (A_k = (lower + upper) / 2,
    B_k = ((upper - lower) / 2)^2 k^2 / (4 k^2 - 1)) and Stieltjes-Wigert for a
    log-normal one (ln X ~ N(mu, s^2), q = e^{s^2}: A_k = e^mu (q^k (q + 1) - 1) q^{k - 1/2},
    B_k = e^{2 mu} (q^k - 1) q^{3k - 2}).

    >>> rec = recurrence_coefficients([{"distribution": "normal", "mean": 1.0, "std": 2.0}], 3)
    >>> rec[0, 0].tolist(), rec[1, 0].tolist()
    ([1.0, 1.0, 1.0, 1.0], [1.0, 4.0, 8.0, 12.0])
    """
    from lvuq.uq.distributions import DISTRIBUTIONS, lognormal_parameters

    k = np.arange(int(order) + 1, dtype=float)
    out = np.empty((2, len(inputs), int(order) + 1))
    for j, spec in enumerate(inputs):
        kind = spec["distribution"]
        if kind == "normal":  # shift mean, scale std of the standard normal's (0, k)
            a = np.zeros_like(k) * float(spec["std"]) + float(spec["mean"])
            b = 1.0 * k * float(spec["std"]) * float(spec["std"])
        elif kind == "uniform":  # of the uniform on [-1, 1]: (0, k^2 / (4 k^2 - 1))
            lo, hi = float(spec["lower"]), float(spec["upper"])
            scale, shift = (hi - lo) / 2.0, lo - -1.0 * (hi - lo) / 2.0
            a = np.zeros_like(k) * scale + shift
            with np.errstate(divide="ignore", invalid="ignore"):
                b = k * k / (4.0 * k * k - 1) * scale * scale
        elif kind == "lognormal":  # the standard log-normal's, scaled by e^mu
            mu, sd = lognormal_parameters(float(spec["mean"]), float(spec["std"]))
            e, s2, scale = math.e, sd * sd, math.e ** mu  # scalar powers: numpy's vector pow may round differently
            a = np.array([(e ** (n * s2) * (e ** s2 + 1) - 1) * e ** (0.5 * (2 * n - 1) * s2) * scale
                          for n in range(int(order) + 1)])
            b = np.array([(e ** (n * s2) - 1) * e ** ((3 * n - 2) * s2) * scale * scale for n in range(int(order) + 1)])
        else:
            raise ValueError(f"unknown distribution {kind!r}; allowed: {', '.join(DISTRIBUTIONS)}")
        out[0, j], out[1, j] = a, b
        out[1, j, 0] = 1.0
    return out


_REC_CACHE: dict[tuple[str, int], np.ndarray] = {}


def cached_recurrence(inputs: Sequence[Mapping], order: int) -> np.ndarray:
    """:func:`recurrence_coefficients`, cached per process by the inputs and the order (an adaptive design
    refits after every batch, a calibration loads a surrogate per QoI column). The array is shared: do not
    modify it."""
    import json

    key = (json.dumps([dict(i) for i in inputs], sort_keys=True), int(order))
    if key not in _REC_CACHE:
        if len(_REC_CACHE) > 64:
            _REC_CACHE.clear()
        _REC_CACHE[key] = recurrence_coefficients(inputs, order)
    return _REC_CACHE[key]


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

    >>> u01 = [{"name": "x1", "distribution": "uniform", "lower": 0.0, "upper": 1.0}]
    >>> t, w = gauss_rule(recurrence_coefficients(u01, 2), [2])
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
        Input mappings (:mod:`lvuq.uq.distributions`), in column order.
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

    #: the kind of surrogate (the Gaussian-process emulator's is "gp")
    kind = "pce"

    @property
    def input_names(self) -> list[str]:
        return [s["name"] for s in self.inputs]

    @property
    def terms(self) -> int:
        """Number of coefficients kept."""
        return int(self.coefficients.size)

    def recurrence(self, order: int | None = None) -> np.ndarray:
        """Recurrence coefficients (2, d, K + 1), K = max(order, max exponent), cached."""
        need = max(int(self.multi_indices.max(initial=0)), int(order or 0))
        if self._rec is None or self._rec.shape[2] < need + 1:
            self._rec = cached_recurrence(self.inputs, need)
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

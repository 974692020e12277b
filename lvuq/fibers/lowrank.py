"""The squared-exponential covariance and its low-rank pivoted Cholesky factorisation.

``Q_ij = sigma^2 exp(-|x_i - x_j|^2 / (2 l^2))`` is dense, so it is never
formed: :func:`pivoted_cholesky` computes kernel columns on the fly and stops
on the mass-weighted residual trace (see :mod:`lvuq.fibers.kl` for why that
bounds the eigenvalue error); memory O(n r).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lvuq.errors import InputError

__all__ = ["DEFAULT_TOL", "CholeskyFactor", "pivoted_cholesky", "squared_exponential"]

log = logging.getLogger(__name__)

DEFAULT_TOL = 1e-8
"""Default relative mass-weighted residual trace of the pivoted Cholesky."""


def squared_exponential(x: np.ndarray, y: np.ndarray, sigma: float, length: float) -> np.ndarray:
    """Covariance matrix ``sigma^2 exp(-|x_i - y_j|^2 / (2 l^2))``, shape (len(x), len(y)).

    >>> round(float(squared_exponential(np.zeros((1, 3)), np.ones((1, 3)), 2.0, 1.0)[0, 0]), 6)
    0.892521
    """
    from scipy.spatial.distance import cdist

    return sigma**2 * np.exp(-0.5 * cdist(x, y, "sqeuclidean") / length**2)


@dataclass(frozen=True, eq=False)
class CholeskyFactor:
    """A pivoted Cholesky factor ``Q ~ L L^T`` of the covariance matrix.

    Attributes
    ----------
    blocks : tuple of (r_i, n) arrays, rad
        Consecutive row blocks of ``L^T`` (kept apart so that the factor is
        never copied; :attr:`L` joins them).
    pivots : (r,) int array, the vertices chosen, in order
    residual_diagonal : (n,) array, ``diag(Q - L L^T)`` in rad^2 (>= 0 up to rounding)
    residual : float, ``sum_i w_i E_ii / (sigma^2 sum_i w_i)`` at the end
    converged : bool, False if ``max_rank`` stopped it before ``tol``
    """

    blocks: tuple
    pivots: np.ndarray
    residual_diagonal: np.ndarray
    residual: float
    converged: bool

    @property
    def rank(self) -> int:
        return int(self.pivots.size)

    @property
    def L(self) -> np.ndarray:
        """The factor as one (n, r) array (a copy; for small problems and tests)."""
        return np.concatenate(self.blocks).T

    def offsets(self) -> list[tuple[int, int]]:
        """Column ranges of L held by each block."""
        ends = np.cumsum([b.shape[0] for b in self.blocks])
        return [(int(e - b.shape[0]), int(e)) for b, e in zip(self.blocks, ends)]


def pivoted_cholesky(points: np.ndarray, sigma: float, length: float, *,
                     weights: np.ndarray | None = None, tol: float = DEFAULT_TOL,
                     max_rank: int | None = None, block: int = 256) -> CholeskyFactor:
    """Greedy pivoted Cholesky of the squared-exponential covariance matrix.

    Each step takes the vertex with the largest residual variance as pivot,
    evaluates that kernel column (vectorised over all vertices) and updates
    the residual diagonal; no n x n matrix is formed (memory O(n r)).

    Parameters
    ----------
    points : (n, 3) array, cm
    sigma, length : field std (rad) and correlation length (cm)
    weights : (n,) array, optional
        Vertex weights of the stopping criterion (the lumped mass in
        :func:`compute_kl`); uniform (plain trace) if omitted.
    tol : float
        Stop when ``sum_i w_i E_ii <= tol * sigma^2 * sum_i w_i``.
    max_rank : int, optional
        Hard limit on the rank (default n).
    block : int
        Rows of ``L^T`` allocated at a time.
    """
    x = np.ascontiguousarray(np.asarray(points, dtype=float).T)  # (3, n)
    n = x.shape[1]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    if max_rank is not None and max_rank < 1:
        raise InputError(f"pivoted_cholesky: max_rank={max_rank!r} must be >= 1")
    max_rank = n if max_rank is None else min(int(max_rank), n)
    var = sigma**2
    target = tol * var * float(w.sum())
    d = np.full(n, var)
    full: list[np.ndarray] = []  # completed (block, n) pieces of L^T
    cur = np.empty((min(block, max_rank), n))
    k_cur = 0
    pivots: list[int] = []
    g = -0.5 / length**2
    err = float(w @ d)
    while len(pivots) < max_rank and err > target:
        p = int(np.argmax(d))
        dp = d[p]
        if dp <= 0.0:
            break
        col = (x[0] - x[0, p]) ** 2
        col += (x[1] - x[1, p]) ** 2
        col += (x[2] - x[2, p]) ** 2
        col *= g
        np.exp(col, out=col)
        col *= var
        for piece in full:
            col -= piece[:, p] @ piece
        if k_cur:
            col -= cur[:k_cur, p] @ cur[:k_cur]
        col[pivots] = 0.0  # exact zeros above the diagonal of L[pivots]
        col /= np.sqrt(dp)
        cur[k_cur] = col
        k_cur += 1
        d -= col * col
        d[p] = 0.0
        np.maximum(d, 0.0, out=d)
        pivots.append(p)
        err = float(w @ d)
        if k_cur == cur.shape[0]:
            full.append(cur)
            cur = np.empty((min(block, max(max_rank - len(pivots), 1)), n))
            k_cur = 0
    if k_cur or not full:
        full.append(cur[:k_cur].copy())  # drop the unused rows of the last block
    total = var * float(w.sum())
    return CholeskyFactor(blocks=tuple(full), pivots=np.array(pivots, dtype=np.int64),
                          residual_diagonal=d, residual=err / total, converged=err <= target)

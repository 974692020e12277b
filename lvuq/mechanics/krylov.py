"""Right-preconditioned (flexible) GMRES for the Newton systems.

SciPy's ``gmres`` preconditions from the left: its inner iteration
minimises ``|M^-1 r|`` and checks the true residual only at the end of a
restart cycle. With the factors of a nearby (or the symmetric part of the
current) tangent as ``M`` the inner test is often met while the true
residual is still a little above the tolerance, so one cycle "fails" and
the caller refactors for nothing. Preconditioned from the right,
``A M^-1 y = b`` with ``x = M^-1 y``, the minimised residual *is* the true
one (up to rounding), so the iteration stops exactly when the system is
solved to the tolerance asked for. The preconditioned vectors are kept
(flexible GMRES), which costs one vector per iteration and no extra
preconditioner application at the end.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["right_gmres"]


def _givens(a: float, b: float) -> tuple[float, float, float]:
    if b == 0.0:
        return 1.0, 0.0, a
    r = float(np.hypot(a, b))
    return a / r, b / r, r


def right_gmres(
    matvec: Callable[[np.ndarray], np.ndarray],
    psolve: Callable[[np.ndarray], np.ndarray],
    b: np.ndarray,
    rtol: float,
    restart: int = 40,
    cycles: int = 2,
) -> tuple[np.ndarray, int, int, float]:
    """Solve ``A x = b`` to ``|b - A x| <= rtol |b|`` by right-preconditioned GMRES from ``x = 0``.

    Parameters
    ----------
    matvec, psolve
        ``v -> A v`` and ``v -> M^-1 v``.
    b
        Right-hand side (n,).
    rtol
        Relative tolerance of the true residual.
    restart, cycles
        Krylov vectors per cycle and the number of cycles.

    Returns
    -------
    x, info, iterations, relres
        ``info`` is 0 when the tolerance was met, else 1; ``relres`` is
        ``|b - A x| / |b|`` of the result.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[4.0, 1.0], [0.5, 3.0]])
    >>> x, info, it, res = right_gmres(lambda v: A @ v, lambda v: v / np.diag(A), np.array([1.0, 2.0]), 1e-12)
    >>> info, bool(np.allclose(A @ x, [1.0, 2.0]))
    (0, True)
    """
    b = np.asarray(b, dtype=float)
    x = np.zeros_like(b)
    bn = float(np.linalg.norm(b))
    tol = rtol * bn
    if bn == 0.0:
        return x, 0, 0, 0.0
    r = b.copy()
    iterations = 0
    for _ in range(cycles):
        beta = float(np.linalg.norm(r))
        if beta <= tol:
            return x, 0, iterations, beta / bn
        V = np.empty((restart + 1, b.size))
        Z = np.empty((restart, b.size))
        H = np.zeros((restart + 1, restart))
        cs, sn = np.zeros(restart), np.zeros(restart)
        g = np.zeros(restart + 1)
        g[0] = beta
        V[0] = r / beta
        k = 0
        for j in range(restart):
            Z[j] = psolve(V[j])
            w = matvec(Z[j])
            for _pass in range(2):  # classical Gram-Schmidt, twice (as accurate as modified, in two BLAS calls)
                h = V[: j + 1] @ w
                w -= h @ V[: j + 1]
                H[: j + 1, j] += h
            hn = float(np.linalg.norm(w))
            H[j + 1, j] = hn
            for i in range(j):
                H[i, j], H[i + 1, j] = cs[i] * H[i, j] + sn[i] * H[i + 1, j], -sn[i] * H[i, j] + cs[i] * H[i + 1, j]
            cs[j], sn[j], H[j, j] = _givens(H[j, j], hn)
            H[j + 1, j] = 0.0
            g[j + 1] = -sn[j] * g[j]
            g[j] = cs[j] * g[j]
            iterations += 1
            k = j + 1
            if abs(g[j + 1]) <= tol or hn == 0.0:
                break
            V[j + 1] = w / hn
        y = solve_triangular(H[:k, :k], g[:k])
        x += y @ Z[:k]
        r = b - matvec(x)
    rn = float(np.linalg.norm(r))
    return x, (0 if rn <= tol else 1), iterations, rn / bn

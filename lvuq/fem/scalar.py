"""P1 scalar matrices (mass, stiffness) and the P1 gradients.

Used by the LDRB Laplace problems and the Karhunen-Loeve mass matrix.
Everything is vectorised over cells.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["p1_gradients", "p1_mass", "p1_stiffness"]


def p1_gradients(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the four P1 hat functions and the cell volumes.

    Parameters
    ----------
    points : (n, 3) array
    cells : (m, 4) int array

    Returns
    -------
    grads : (m, 4, 3) array, constant gradient of each local hat function
    volumes : (m,) array, signed cell volumes
    """
    x = points[cells]  # (m, 4, 3)
    jac = np.swapaxes(x[:, 1:] - x[:, :1], 1, 2)  # (m, 3, 3) columns x_i - x_0
    det = np.linalg.det(jac)
    inv = np.linalg.inv(jac)  # rows: gradients of barycentric l1..l3
    grads = np.empty((cells.shape[0], 4, 3))
    grads[:, 1:] = inv
    grads[:, 0] = -inv.sum(axis=1)
    return grads, det / 6.0


def _pattern(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rows = np.repeat(cells, 4, axis=1).ravel()
    cols = np.tile(cells, (1, 4)).ravel()
    return rows, cols


def p1_stiffness(points: np.ndarray, cells: np.ndarray) -> sp.csr_matrix:
    """P1 Laplace stiffness matrix ``K_ij = int grad phi_i . grad phi_j``."""
    grads, vol = p1_gradients(points, cells)
    local = np.einsum("cid,cjd,c->cij", grads, grads, np.abs(vol))
    rows, cols = _pattern(cells)
    n = points.shape[0]
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=(n, n)).tocsr()


def p1_mass(points: np.ndarray, cells: np.ndarray) -> sp.csr_matrix:
    """Consistent P1 mass matrix ``M_ij = int phi_i phi_j``.

    >>> import numpy as np
    >>> pts = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> round(float(p1_mass(pts, np.array([[0, 1, 2, 3]])).sum()), 12)  # = volume 1/6
    0.166666666667
    """
    _, vol = p1_gradients(points, cells)
    ref = (np.ones((4, 4)) + np.eye(4)) / 20.0
    local = np.abs(vol)[:, None, None] * ref[None]
    rows, cols = _pattern(cells)
    n = points.shape[0]
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=(n, n)).tocsr()

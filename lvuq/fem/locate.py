"""Point location in a tetrahedral mesh and evaluation of P1/P2 fields (probes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from lvuq.errors import InputError
from lvuq.fem.mesh import Mesh

__all__ = ["Located", "locate", "evaluate"]


@dataclass(frozen=True)
class Located:
    """Cells (k,) containing the points and the barycentric coordinates (k, 4)."""

    cells: np.ndarray
    bary: np.ndarray


def _bary(mesh: Mesh, cells: np.ndarray, x: np.ndarray) -> np.ndarray:
    v = mesh.points[mesh.cells[cells]]  # (..., 4, 3)
    T = np.swapaxes(v[..., 1:, :] - v[..., :1, :], -1, -2)
    lam = np.linalg.solve(T, (x - v[..., 0, :])[..., None])[..., 0]
    return np.concatenate([1.0 - lam.sum(axis=-1, keepdims=True), lam], axis=-1)


def locate(mesh: Mesh, points: np.ndarray, candidates: int = 32, tol: float = 1e-9) -> Located:
    """Find the cell of each reference point.

    Parameters
    ----------
    mesh
        The mesh.
    points : (k, 3) array
        Reference coordinates (cm).
    candidates
        Cells tried per point, nearest centroids first; all cells if none fits.
    tol
        Barycentric tolerance: points outside by less than this count as inside.

    Raises
    ------
    InputError
        A point outside the mesh.
    """
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    centroids = mesh.points[mesh.cells].mean(axis=1)
    tree = cKDTree(centroids)
    kk = min(candidates, mesh.n_cells)
    _, near = tree.query(x, k=kk)
    near = near.reshape(len(x), kk)
    lam = _bary(mesh, near, x[:, None, :])  # (k, c, 4)
    score = lam.min(axis=2)
    best = np.argmax(score, axis=1)
    cells = near[np.arange(len(x)), best]
    bary = lam[np.arange(len(x)), best]
    for i in np.flatnonzero(score[np.arange(len(x)), best] < -tol):
        lam_all = _bary(mesh, np.arange(mesh.n_cells), x[i][None, :])
        j = int(np.argmax(lam_all.min(axis=1)))
        if lam_all[j].min() < -tol:
            raise InputError(f"{mesh.source}: probe point {x[i].tolist()} is outside the mesh")
        cells[i], bary[i] = j, lam_all[j]
    return Located(cells, bary)


def evaluate(space, u: np.ndarray, located: Located) -> np.ndarray:
    """Value of a vector field (n_dofs,) of ``space`` at located points, (k, 3)."""
    xi = located.bary[:, 1:]
    phi = space.element.values(xi)  # (k, nb)
    U = np.asarray(u).reshape(-1, 3)[space.cell_nodes[located.cells]]  # (k, nb, 3)
    return np.einsum("ka,kai->ki", phi, U)

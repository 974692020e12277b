"""Boundary (facet) integration on P1/P2 tetrahedral spaces.

Every boundary triangle is matched to the cell it bounds and to the local
face of that cell (face i is opposite vertex i). Facet quadrature points are
mapped into the cell's reference coordinates, so the cell's shape functions
and gradients are available on the facet (the follower pressure needs the
deformation gradient there). For P2 the facet carries the 6 nodes of the
quadratic triangle; the other cell nodes' shape functions vanish on it.
"""

from __future__ import annotations

import numpy as np

from lvuq.errors import MeshError
from lvuq.fem.assembly import Space
from lvuq.fem.elements import LOCAL_FACES
from lvuq.fem.quadrature import triangle_rule

__all__ = ["FacetSpace", "facet_cells"]

_REF_VERTICES = np.vstack([np.zeros(3), np.eye(3)])


def facet_cells(cells: np.ndarray, triangles: np.ndarray, source: str = "<mesh>") -> tuple[np.ndarray, np.ndarray]:
    """The cell of each boundary triangle and its local face.

    Parameters
    ----------
    cells : (m, 4) int array
    triangles : (k, 3) int array
    source : mesh name for error messages

    Returns
    -------
    cell : (k,) int array
    local_face : (k,) int array in 0..3 (the face opposite that local vertex)
    """
    n = int(cells.max()) + 1
    faces = np.sort(cells[:, LOCAL_FACES], axis=2).reshape(-1, 3).astype(np.int64)
    keys = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]
    order = np.argsort(keys)
    tri = np.sort(np.asarray(triangles, dtype=np.int64), axis=1)
    tkeys = (tri[:, 0] * n + tri[:, 1]) * n + tri[:, 2]
    pos = np.searchsorted(keys[order], tkeys)
    pos = np.minimum(pos, keys.size - 1)
    found = keys[order][pos] == tkeys
    if not np.all(found):
        bad = int(np.flatnonzero(~found)[0])
        raise MeshError(f"{source}: facet {triangles[bad].tolist()} is not a face of any cell")
    flat = order[pos]
    return flat // 4, flat % 4


class FacetSpace:
    """Quadrature data of a space on a group of boundary triangles.

    Parameters
    ----------
    space
        The cell space.
    triangles : (k, 3) int array
        Boundary triangles (any vertex order).
    degree
        Degree of the triangle rule; default ``2 * element degree``.

    Attributes
    ----------
    cell : (k,) int array, the cell of each facet
    values : (k, qf, nb) shape functions of that cell at the facet points
    grads : (k, qf, nb, 3) their physical gradients (1/cm)
    normal_da : (k, qf, 3) outward unit normal times quadrature weight times area (cm^2)
    da : (k, qf) quadrature weight times area (cm^2)
    dofs : (k, 3 nb) the cell's dofs
    """

    def __init__(self, space: Space, triangles: np.ndarray, degree: int | None = None):
        mesh = space.mesh
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.space = space
        self.triangles = triangles
        rule = triangle_rule(degree if degree is not None else 2 * space.element.degree)
        self.cell, face = facet_cells(np.asarray(mesh.cells), triangles, mesh.source)
        cells = np.asarray(mesh.cells)[self.cell]  # (k, 4)
        # Local index of each triangle vertex in its cell.
        local = np.argmax(cells[:, None, :] == triangles[:, :, None], axis=2)  # (k, 3)
        lam = np.column_stack([1.0 - rule.points.sum(axis=1), rule.points])  # (qf, 3)
        xi = np.einsum("qt,ktd->kqd", lam, _REF_VERTICES[local])  # (k, qf, 3)
        k, qf = xi.shape[:2]
        el = space.element
        self.values = el.values(xi.reshape(-1, 3)).reshape(k, qf, el.n_nodes)
        ref = el.gradients(xi.reshape(-1, 3)).reshape(k, qf, el.n_nodes, 3)
        self.grads = np.einsum("kqnr,krd->kqnd", ref, space.inv_jac[self.cell], optimize=True)
        x = mesh.points[triangles]
        area_vec = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])  # 2 * area * unit normal
        opposite = mesh.points[cells[np.arange(k), face]]
        flip = np.einsum("kd,kd->k", area_vec, x.mean(axis=1) - opposite) < 0
        area_vec[flip] *= -1.0
        self.normal_da = area_vec[:, None, :] * rule.weights[None, :, None]
        self.da = np.linalg.norm(area_vec, axis=1)[:, None] * rule.weights[None, :]
        self.dofs = space.cell_dofs[self.cell]
        self.rule = rule

    @property
    def area(self) -> float:
        """Total reference area (cm^2)."""
        return float(self.da.sum())

"""Lagrange P1 and P2 tetrahedra.

Node numbering of P2: the four vertices, then the edge midpoints in the VTK
order (0,1), (1,2), (0,2), (0,3), (1,3), (2,3). Global P2 nodes are the mesh
vertices (same indices) followed by the unique mesh edges.

Shape functions are written in barycentric coordinates
``l0 = 1 - x - y - z, l1 = x, l2 = y, l3 = z`` of reference point (x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lvuq.errors import InputError

__all__ = ["ELEMENTS", "Element", "element", "LOCAL_EDGES", "LOCAL_FACES", "p2_dofmap"]

LOCAL_EDGES = np.array([[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 3]])
#: Local face i is opposite vertex i.
LOCAL_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])

_DBARY = np.array([[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def _bary(xi: np.ndarray) -> np.ndarray:
    xi = np.atleast_2d(xi)
    return np.column_stack([1.0 - xi.sum(axis=1), xi])


@dataclass(frozen=True)
class Element:
    """A scalar Lagrange element on the reference tetrahedron.

    Attributes
    ----------
    name
        ``"P1"`` or ``"P2"``.
    n_nodes
        Nodes per cell (4 or 10).
    degree
        Polynomial degree (1 or 2).
    """

    name: str
    n_nodes: int
    degree: int

    def values(self, xi: np.ndarray) -> np.ndarray:
        """Shape functions at reference points ``xi`` (q, 3) -> (q, n_nodes)."""
        lam = _bary(xi)
        if self.degree == 1:
            return lam
        vert = lam * (2.0 * lam - 1.0)
        edge = 4.0 * lam[:, LOCAL_EDGES[:, 0]] * lam[:, LOCAL_EDGES[:, 1]]
        return np.hstack([vert, edge])

    def gradients(self, xi: np.ndarray) -> np.ndarray:
        """Reference gradients at ``xi`` (q, 3) -> (q, n_nodes, 3)."""
        lam = _bary(xi)
        q = lam.shape[0]
        if self.degree == 1:
            return np.broadcast_to(_DBARY, (q, 4, 3)).copy()
        vert = (4.0 * lam - 1.0)[:, :, None] * _DBARY[None]
        i, j = LOCAL_EDGES[:, 0], LOCAL_EDGES[:, 1]
        edge = 4.0 * (lam[:, i, None] * _DBARY[None, j] + lam[:, j, None] * _DBARY[None, i])
        return np.concatenate([vert, edge], axis=1)

    def nodes(self) -> np.ndarray:
        """Reference coordinates of the nodes, (n_nodes, 3)."""
        vert = np.vstack([np.zeros(3), np.eye(3)])
        if self.degree == 1:
            return vert
        return np.vstack([vert, 0.5 * (vert[LOCAL_EDGES[:, 0]] + vert[LOCAL_EDGES[:, 1]])])


_ELEMENTS = {"P1": Element("P1", 4, 1), "P2": Element("P2", 10, 2)}
#: Names of the displacement elements (the one list every input file checks against).
ELEMENTS: tuple[str, ...] = tuple(_ELEMENTS)


def element(name: str) -> Element:
    """The element called ``name`` (``"P1"`` or ``"P2"``).

    >>> element("P2").values(np.array([[0.25, 0.25, 0.25]])).sum()
    np.float64(1.0)
    """
    if name not in _ELEMENTS:
        raise InputError(f"element {name!r} not known; allowed: P1, P2")
    return _ELEMENTS[name]


def p2_dofmap(cells: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Global P2 node numbers of each cell and the mesh edges.

    Parameters
    ----------
    cells : (m, 4) int array
    n_vertices : number of mesh vertices

    Returns
    -------
    nodes : (m, 10) int array, vertices then edge nodes ``n_vertices + edge``
    edges : (n_edges, 2) int array, sorted vertex pairs of the unique edges
    """
    pairs = np.sort(cells[:, LOCAL_EDGES], axis=2).reshape(-1, 2)  # (m*6, 2)
    key = pairs[:, 0].astype(np.int64) * n_vertices + pairs[:, 1]
    uniq, inverse = np.unique(key, return_inverse=True)
    edges = np.column_stack([uniq // n_vertices, uniq % n_vertices]).astype(np.int64)
    nodes = np.hstack([cells, n_vertices + inverse.reshape(-1, 6)])
    return nodes.astype(np.int64), edges

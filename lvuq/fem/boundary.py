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

from lvuq.errors import InputError, MeshError
from lvuq.fem.assembly import Space
from lvuq.fem.elements import LOCAL_FACES
from lvuq.fem.quadrature import triangle_rule

__all__ = ["FacetSpace", "FacetTopology", "facet_cells", "plane_normal", "NodalBasis", "normal_constraint_basis", "PLANE_TOLERANCE"]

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


class FacetTopology:
    """What a :class:`FacetSpace` takes from the topology alone: the same for every vertex position of the mesh.

    ``cell`` and local face of each triangle, the shape functions (k, qf, nb)
    and their reference gradients (k, qf, nb, 3) at the facet's quadrature
    points, the vertex opposite each facet in its cell (to orient the normal).
    A shape study moves the vertices sample after sample and keeps this.
    """

    def __init__(self, space: Space, triangles: np.ndarray, degree: int | None = None):
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.rule = rule = triangle_rule(degree if degree is not None else 2 * space.element.degree)
        all_cells = np.asarray(space.mesh.cells)
        self.cell, face = facet_cells(all_cells, triangles, space.mesh.source)
        cells = all_cells[self.cell]  # (k, 4)
        # Local index of each triangle vertex in its cell.
        local = np.argmax(cells[:, None, :] == triangles[:, :, None], axis=2)  # (k, 3)
        lam = np.column_stack([1.0 - rule.points.sum(axis=1), rule.points])  # (qf, 3)
        xi = np.einsum("qt,ktd->kqd", lam, _REF_VERTICES[local])  # (k, qf, 3)
        k, qf = xi.shape[:2]
        el = space.element
        self.values = el.values(xi.reshape(-1, 3)).reshape(k, qf, el.n_nodes)
        self.ref_grads = el.gradients(xi.reshape(-1, 3)).reshape(k, qf, el.n_nodes, 3)
        self.opposite = cells[np.arange(k), face]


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
    topology
        The :class:`FacetTopology` of these triangles on this space's cells
        (built when not given; a moved mesh reuses the template's).

    Attributes
    ----------
    cell : (k,) int array, the cell of each facet
    values : (k, qf, nb) shape functions of that cell at the facet points
    grads : (k, qf, nb, 3) their physical gradients (1/cm)
    normal_da : (k, qf, 3) outward unit normal times quadrature weight times area (cm^2)
    da : (k, qf) quadrature weight times area (cm^2)
    dofs : (k, 3 nb) the cell's dofs
    """

    def __init__(self, space: Space, triangles: np.ndarray, degree: int | None = None,
                 topology: "FacetTopology | None" = None):
        mesh = space.mesh
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.space = space
        self.triangles = triangles
        if topology is None:
            topology = FacetTopology(space, triangles, degree)
        self.topology = topology
        rule = topology.rule
        self.cell = topology.cell
        self.values = topology.values
        self.grads = np.ascontiguousarray(np.einsum("kqnr,krd->kqnd", topology.ref_grads, space.inv_jac[self.cell],
                                                    optimize=True))
        x = mesh.points[triangles]
        area_vec = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])  # 2 * area * unit normal
        opposite = mesh.points[topology.opposite]
        flip = np.einsum("kd,kd->k", area_vec, x.mean(axis=1) - opposite) < 0
        area_vec[flip] *= -1.0
        self.normal_da = np.ascontiguousarray(area_vec[:, None, :] * rule.weights[None, :, None])
        self.da = np.linalg.norm(area_vec, axis=1)[:, None] * rule.weights[None, :]
        self.dofs = space.cell_dofs[self.cell]
        self.rule = rule

    @property
    def area(self) -> float:
        """Total reference area (cm^2)."""
        return float(self.da.sum())


#: Largest deviation |n_f - N| of a facet's unit normal from the group's mean normal for a group to count as planar.
PLANE_TOLERANCE = 1e-6


def plane_normal(fs: FacetSpace, name: str, tolerance: float = PLANE_TOLERANCE) -> np.ndarray:
    """Outward unit normal (3,) of a planar facet group; :class:`~lvuq.errors.InputError` if it is not planar.

    The normal is the area-weighted mean of the facets' outward normals; the
    group is planar when every facet normal is within ``tolerance`` of it and
    every vertex within ``tolerance`` times the group's diameter of the plane.
    """
    area_vec = fs.normal_da.sum(axis=1)  # (k, 3): area times unit normal
    total = area_vec.sum(axis=0)
    if fs.triangles.shape[0] == 0 or not np.linalg.norm(total) > 0:
        raise InputError(f"normal Dirichlet on {name!r}: the facet group is empty or has no net normal")
    N = total / np.linalg.norm(total)
    unit = area_vec / np.linalg.norm(area_vec, axis=1, keepdims=True)
    spread = float(np.max(np.linalg.norm(unit - N, axis=1)))
    x = fs.space.mesh.points[np.unique(fs.triangles)]
    diameter = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))
    offset = float(np.max(np.abs((x - x.mean(axis=0)) @ N)))
    if spread > tolerance or offset > tolerance * diameter:
        angle = float(np.degrees(2.0 * np.arcsin(min(1.0, spread / 2.0))))
        raise InputError(f"normal Dirichlet on {name!r}: the facet group is not planar (facet normals spread up to "
                         f"{angle:.3g} degrees from the mean normal {np.round(N, 6).tolist()}, vertices up to "
                         f"{offset:.3g} from its plane; tolerance {tolerance:g}); use components instead")
    return N


class NodalBasis:
    """Orthonormal nodal bases at some nodes: ``w_node = Q^T u_node`` (interleaved dofs ``3 node + comp``).

    Parameters
    ----------
    nodes : (k,) int array, sorted
    Q : (k, 3, 3) orthonormal matrices whose columns are the new basis vectors
    pattern_positions
        Filled on first use by :meth:`transform_matrix_data`.

    The change of basis ``u = T w`` (T block diagonal, identity elsewhere)
    turns a residual into ``T^T r`` and a tangent into ``T^T K T``; the
    tangent keeps its sparsity (3 x 3 node blocks), so the transform acts on
    the CSR data in place.
    """

    def __init__(self, nodes: np.ndarray, Q: np.ndarray):
        self.nodes = np.asarray(nodes, dtype=np.int64)
        self.Q = np.asarray(Q, dtype=float)
        self._positions: dict = {}

    def to_basis(self, u: np.ndarray) -> np.ndarray:
        """``T^T u`` (n,) (a copy)."""
        w = np.array(u, dtype=float, copy=True)
        w3 = w.reshape(-1, 3)
        w3[self.nodes] = np.einsum("kmi,km->ki", self.Q, w3[self.nodes])
        return w

    def abs_to_basis(self, r: np.ndarray) -> np.ndarray:
        """``|T|^T r`` (n,): how magnitudes of nodal terms transform (round-off scales)."""
        w = np.array(r, dtype=float, copy=True)
        w3 = w.reshape(-1, 3)
        w3[self.nodes] = np.einsum("kmi,km->ki", np.abs(self.Q), w3[self.nodes])
        return w

    def from_basis(self, w: np.ndarray) -> np.ndarray:
        """``T w`` (n,) (a copy)."""
        u = np.array(w, dtype=float, copy=True)
        u3 = u.reshape(-1, 3)
        u3[self.nodes] = np.einsum("kim,km->ki", self.Q, u3[self.nodes])
        return u

    def _pattern_positions(self, indptr: np.ndarray, indices: np.ndarray):
        key = (indptr.size, indices.size)
        if key not in self._positions:
            local = np.full(indptr.size // 3 + 1, -1, dtype=np.int64)
            local[self.nodes] = np.arange(self.nodes.size)
            # rows 3I, 3I+1, 3I+2 of a rotated node I have the same columns
            starts = [np.arange(indptr[3 * I], indptr[3 * I + 1]) for I in self.nodes]
            lengths = np.array([s.size for s in starts], dtype=np.int64)
            first = np.concatenate(starts) if starts else np.zeros(0, dtype=np.int64)
            row_node = np.repeat(np.arange(self.nodes.size), lengths)
            shift = np.array([[indptr[3 * I + m] - indptr[3 * I] for m in range(3)] for I in self.nodes],
                             dtype=np.int64).reshape(-1, 3)
            rowpos = first[:, None] + shift[row_node]
            # columns 3J, 3J+1, 3J+2 are contiguous in every row (sorted indices)
            p = np.flatnonzero((indices % 3 == 0) & (local[indices // 3] >= 0))
            colpos = p[:, None] + np.arange(3)
            self._positions[key] = (rowpos, row_node, colpos, local[indices[p] // 3])
        return self._positions[key]

    def transform_matrix_data(self, data: np.ndarray, indptr: np.ndarray, indices: np.ndarray) -> None:
        """In place: the CSR data of K (sorted, node-block complete) becomes that of ``T^T K T``."""
        rowpos, row_node, colpos, col_node = self._pattern_positions(indptr, indices)
        data[colpos] = np.einsum("bm,bmj->bj", data[colpos], self.Q[col_node])
        data[rowpos] = np.einsum("bm,bmi->bi", data[rowpos], self.Q[row_node])


def normal_constraint_basis(normals: list[tuple[str, np.ndarray, np.ndarray]], fixed_mask: np.ndarray,
                            values: np.ndarray) -> tuple[NodalBasis | None, np.ndarray]:
    """Nodal bases for normal constraints and the fixed dofs of w = T^T u.

    Parameters
    ----------
    normals
        ``(group name, nodes (k,), unit normal (3,))`` per normal constraint.
    fixed_mask : (n,) bool, dofs fixed by component constraints
    values : (n,) their prescribed values

    Returns
    -------
    basis
        At every node of a normal constraint an orthonormal Q whose first r
        columns span the constrained directions there (its normals and its
        fixed axes, r = their rank), or None without normal constraints.
    mask : (n,) bool, the fixed components of w (the first r at those nodes)
    """
    if not normals:
        return None, fixed_mask
    dirs: dict[int, list[np.ndarray]] = {}
    for name, nodes, N in normals:
        for node in nodes.tolist():
            dirs.setdefault(node, []).append(N)
    nodes = np.array(sorted(dirs), dtype=np.int64)
    mask3 = fixed_mask.reshape(-1, 3)
    Q = np.empty((nodes.size, 3, 3))
    rank = np.empty(nodes.size, dtype=np.int64)
    eye = np.eye(3)
    for k, node in enumerate(nodes.tolist()):
        comps = np.flatnonzero(mask3[node])
        if np.any(values[3 * node + comps] != 0.0):
            raise InputError(f"normal Dirichlet: node {node} also has a nonzero prescribed component; "
                             "normal constraints combine only with zero component values")
        D = np.vstack(dirs[node] + [eye[c] for c in comps])
        _, sv, Vt = np.linalg.svd(D)
        r = int(np.sum(sv > 1e-8 * sv[0]))
        Q[k] = Vt.T  # first r columns span the constrained directions
        rank[k] = r
    mask = fixed_mask.copy()
    m3 = mask.reshape(-1, 3)
    m3[nodes] = np.arange(3)[None, :] < rank[:, None]
    return NodalBasis(nodes, Q), mask

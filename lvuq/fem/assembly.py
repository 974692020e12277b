"""Vector-valued function spaces and sparse assembly, vectorised over cells.

A :class:`Space` holds everything about the discretisation that does not
change during a solve (node numbering, physical gradients at quadrature
points, integration weights). A :class:`Pattern` holds the CSR sparsity of
the vector-valued problem: the COO pattern is built once and every later
matrix is filled through a precomputed index map with :func:`numpy.bincount`,
so Newton iterations reuse the structure.

Degrees of freedom are interleaved: dof ``3 * node + component``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lvuq.errors import MeshError
from lvuq.fem.elements import Element, element, p2_dofmap
from lvuq.fem.mesh import Mesh
from lvuq.fem.quadrature import QuadratureRule, tet_rule

__all__ = ["Space", "Pattern", "assemble_vector", "cell_jacobians", "cell_inverses"]


def cell_jacobians(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Affine map of each cell: Jacobian (m, 3, 3) (columns x_i - x_0) and its determinant (m,)."""
    x = points[cells]
    jac = np.swapaxes(x[:, 1:4] - x[:, :1], 1, 2)
    return jac, np.linalg.det(jac)


def cell_inverses(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse Jacobians (m, 3, 3) and determinants (m,) of the cells' affine maps, by cofactors.

    For J = [a, b, c] (columns x_i - x_0) the rows of J^-1 are
    ``(b x c, c x a, a x b) / det J``: the gradients of the barycentric
    coordinates 1..3. A few times faster than :func:`numpy.linalg.inv` on
    many small matrices (the moved meshes of shape studies); equal to it to
    round-off.
    """
    x = points[cells]
    a, b, c = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]
    rows = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1)  # (m, 3, 3)
    det = np.einsum("ci,ci->c", a, rows[:, 0])
    return rows / det[:, None, None], det


class Space:
    """Continuous vector Lagrange space (P1 or P2) on a tetrahedral mesh.

    Parameters
    ----------
    mesh
        The mesh (affine cells).
    element_name
        ``"P1"`` or ``"P2"``.
    quadrature_degree
        Degree of the cell rule; default 1 for P1 (gradients are constant;
        fibers enter at the centroid) and 2 for P2.

    Attributes
    ----------
    cell_nodes : (m, nb) int array, global node numbers (vertices first)
    node_points : (n_nodes, 3) array, node coordinates in cm
    edges : (n_edges, 2) int array (P2 only; empty for P1)
    rule : QuadratureRule
    values : (q, nb) array, shape functions at the quadrature points
    grads : (m, q, nb, 3) array, physical gradients (1/cm)
    dx : (m, q) array, quadrature weights times |det J| (cm^3)
    cell_dofs : (m, 3 nb) int array, dof ``3 node + comp`` at local ``3 a + comp``
    """

    def __init__(self, mesh: Mesh, element_name: str = "P1", quadrature_degree: int | None = None):
        self.mesh = mesh
        self.element: Element = element(element_name)
        nv = mesh.n_vertices
        if self.element.degree == 1:
            self.cell_nodes = np.asarray(mesh.cells, dtype=np.int64)
            self.edges = np.zeros((0, 2), dtype=np.int64)
            self.node_points = np.asarray(mesh.points, dtype=float)
        else:
            self.cell_nodes, self.edges = p2_dofmap(np.asarray(mesh.cells), nv)
            mid = 0.5 * (mesh.points[self.edges[:, 0]] + mesh.points[self.edges[:, 1]])
            self.node_points = np.vstack([mesh.points, mid])
        degree = quadrature_degree if quadrature_degree is not None else self.element.degree
        self.rule: QuadratureRule = tet_rule(degree)
        jac, det = cell_jacobians(mesh.points, mesh.cells)
        if np.any(det <= 0.0):
            bad = int(np.argmin(det))
            raise MeshError(f"{mesh.source}: cell {bad} has non-positive volume {det[bad] / 6:.3e}; cells must be positively oriented")
        self.inv_jac = np.linalg.inv(jac)
        self.det_jac = det
        self.values = self.element.values(self.rule.points)
        ref = self.element.gradients(self.rule.points)  # (q, nb, 3)
        self.grads = np.einsum("qnr,crd->cqnd", ref, self.inv_jac, optimize=True)
        self.dx = det[:, None] * self.rule.weights[None, :]
        nb = self.element.n_nodes
        self.cell_dofs = (3 * self.cell_nodes[:, :, None] + np.arange(3)).reshape(-1, 3 * nb)
        self._pattern: Pattern | None = None
        #: Derived data of users of the space, kept with it (e.g. facet spaces per group).
        self.cache: dict = {}
        #: Derived data that depends on the cells only (e.g. facet nodes, facet positions in the
        #: pattern), shared with the :meth:`moved` spaces of the same topology.
        self.topology_cache: dict = {}

    def moved(self, mesh: Mesh, inverses: tuple[np.ndarray, np.ndarray] | None = None) -> "Space":
        """This space on ``mesh``: the same cells with moved vertices.

        The topology - node numbering, dofs, the sparsity :class:`Pattern`
        with its free-dof blocks and cell positions - is shared with this
        space; the geometry (node points, inverse Jacobians, physical
        gradients, integration weights) is recomputed, and :attr:`cache`
        starts empty (it holds geometric data: facet normals and areas).
        ``inverses``: :func:`cell_inverses` of ``mesh`` when the caller has them.
        """
        if mesh.cells is not self.mesh.cells and not np.array_equal(mesh.cells, self.mesh.cells):
            raise MeshError(f"{mesh.source}: moved mesh: the cells differ from the space's mesh")
        new = object.__new__(Space)
        new.__dict__.update(self.__dict__)
        new.mesh = mesh
        inv, det = inverses if inverses is not None else cell_inverses(np.asarray(mesh.points, dtype=float),
                                                                        np.asarray(mesh.cells))
        if not np.all(det > 0.0):
            bad = int(np.argmin(det))
            raise MeshError(f"{mesh.source}: cell {bad} has non-positive volume {det[bad] / 6:.3e}; cells must be "
                            "positively oriented")
        if self.element.degree == 1:
            new.node_points = np.asarray(mesh.points, dtype=float)
        else:
            mid = 0.5 * (mesh.points[self.edges[:, 0]] + mesh.points[self.edges[:, 1]])
            new.node_points = np.vstack([mesh.points, mid])
        new.inv_jac, new.det_jac = inv, det
        ref = self.element.gradients(self.rule.points)  # (q, nb, 3)
        new.grads = np.einsum("qnr,crd->cqnd", ref, inv, optimize=True)
        new.dx = det[:, None] * self.rule.weights[None, :]
        new._pattern = self.pattern  # built once, shared
        new.cache = {}
        return new

    @property
    def n_nodes(self) -> int:
        return int(self.node_points.shape[0])

    @property
    def n_dofs(self) -> int:
        return 3 * self.n_nodes

    @property
    def pattern(self) -> "Pattern":
        """The CSR pattern of the cell couplings (built on first use)."""
        if self._pattern is None:
            self._pattern = Pattern(self.cell_dofs, self.n_dofs)
        return self._pattern

    def facet_nodes(self, triangles: np.ndarray) -> np.ndarray:
        """Global nodes on boundary triangles (vertices, and edge nodes for P2), unique (k,)."""
        tri = np.asarray(triangles, dtype=np.int64)
        nodes = [np.unique(tri)]
        if self.element.degree == 2:
            nv = self.mesh.n_vertices
            pairs = np.sort(tri[:, [[0, 1], [1, 2], [0, 2]]].reshape(-1, 2), axis=1)
            key = pairs[:, 0] * nv + pairs[:, 1]
            ekey = self.edges[:, 0] * nv + self.edges[:, 1]
            pos = np.searchsorted(ekey, key)
            nodes.append(nv + np.unique(pos))
        return np.concatenate(nodes)

    def interpolate_p1(self, field: np.ndarray) -> np.ndarray:
        """A P1 vertex field (n_vertices, k) at the quadrature points -> (m, q, k).

        One matrix product of the cells' vertex values (m k, 4) with the P1
        shape functions at the points (4, q): a third faster than the
        equivalent einsum on lv-medium, equal to it bit for bit.
        """
        p1 = element("P1").values(self.rule.points)  # (q, 4)
        vals = np.asarray(field, dtype=float)[self.mesh.cells]  # (m, 4, k)
        m, _, k = vals.shape
        return (vals.transpose(0, 2, 1).reshape(-1, 4) @ p1.T).reshape(m, k, -1).transpose(0, 2, 1)

    def vertex_values(self, u: np.ndarray) -> np.ndarray:
        """Nodal vector field (n_dofs,) -> values at the mesh vertices (n_vertices, 3)."""
        return np.asarray(u).reshape(-1, 3)[: self.mesh.n_vertices]


class Pattern:
    """CSR sparsity of local matrices scattered by ``cell_dofs``, built once.

    Parameters
    ----------
    cell_dofs : (m, d) int array
    n : number of global dofs
    """

    def __init__(self, cell_dofs: np.ndarray, n: int):
        cell_dofs = np.asarray(cell_dofs, dtype=np.int64)
        if not self._build_blocked(cell_dofs, n):
            self._build_general(cell_dofs, n)
        self.n = n
        self.nnz = int(self.indices.size)
        self._sub: dict = {}
        self._positions: dict = {}  # cell_positions, per inverse array

    _keys = None
    _node = None  # blocked build: (node keys, number of nodes, base, step) of each node entry

    @property
    def keys(self) -> np.ndarray:
        """Sorted ``row * n + col`` of the entries (nnz,) int64 (built on first use for a blocked pattern)."""
        if self._keys is None:
            rows = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
            self._keys = rows * self.n + self.indices
        return self._keys

    def rows_cols(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of entries at ``positions`` in the CSR data."""
        positions = np.asarray(positions)
        return np.searchsorted(self.indptr, positions, side="right") - 1, self.indices[positions].astype(np.int64)

    def _build_general(self, cell_dofs: np.ndarray, n: int) -> None:
        d = cell_dofs.shape[1]
        rows = np.repeat(cell_dofs, d, axis=1).ravel()
        cols = np.tile(cell_dofs, (1, d)).ravel()
        self._keys, inverse = np.unique(rows * n + cols, return_inverse=True)
        self.map = inverse.astype(np.intp)
        self.indices = (self._keys % n).astype(np.int32)
        counts = np.bincount(self._keys // n, minlength=n)
        self.indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

    def _build_blocked(self, cell_dofs: np.ndarray, n: int) -> bool:
        """Interleaved vector dofs (``3 node + comp``): build the node graph (9x fewer keys) and expand it.

        Same result as :meth:`_build_general` (sorted CSR), in a fraction of the
        time: P2 lv-medium sorts 1.8 million node pairs instead of 16 million dof pairs.
        """
        m, d = cell_dofs.shape
        if d % 3 or n % 3:
            return False
        nb, N = d // 3, n // 3
        nodes = cell_dofs[:, ::3] // 3
        if not np.array_equal(cell_dofs.reshape(m, nb, 3), 3 * nodes[:, :, None] + np.arange(3)):
            return False
        nrows = np.repeat(nodes, nb, axis=1).ravel()
        ncols = np.tile(nodes, (1, nb)).ravel()
        nkeys, nmap = np.unique(nrows * N + ncols, return_inverse=True)
        row_node, col_node = nkeys // N, nkeys % N
        nodeptr = np.concatenate([[0], np.cumsum(np.bincount(row_node, minlength=N))])
        deg = np.diff(nodeptr)
        j = np.arange(nkeys.size) - nodeptr[row_node]  # rank of each node entry in its node row
        # dof entry (3A + i, 3B + k) sits at 9 nodeptr[A] + 3 i deg[A] + 3 j + k
        base = 9 * nodeptr[row_node] + 3 * j  # (nnz_node,)
        step = 3 * deg[row_node]
        indices = np.empty(9 * nkeys.size, dtype=np.int32)
        for i in range(3):
            for k in range(3):
                indices[base + i * step + k] = 3 * col_node + k
        self.indices = indices
        self.indptr = np.concatenate([[0], np.cumsum(np.repeat(3 * deg, 3))]).astype(np.int32)
        self._node = (nkeys, N, base, step)  # locate() searches the node pairs, not the 9x more dof keys
        e = nmap.reshape(m, nb, nb)
        be, se = base[e].astype(np.intp), step[e].astype(np.intp)
        three = np.arange(3, dtype=np.intp)
        # one broadcast pass: entry (cell, a, i, b, k) = base + i * step + k
        out = be[:, :, None, :, None] + three[None, None, :, None, None] * se[:, :, None, :, None] + three
        self.map = out.reshape(-1)
        return True

    def locate(self, local_dofs: np.ndarray) -> np.ndarray:
        """Positions in the CSR data of the entries of local matrices on ``local_dofs`` (k, d')."""
        d = local_dofs.shape[1]
        rows = np.repeat(local_dofs, d, axis=1).ravel().astype(np.int64)
        cols = np.tile(local_dofs, (1, d)).ravel().astype(np.int64)
        if self._node is not None:  # blocked: the node pair, then the component offsets (see _build_blocked)
            nkeys, N, base, step = self._node
            (a, i), (b, k) = np.divmod(rows, 3), np.divmod(cols, 3)
            key = a * N + b
            at = np.searchsorted(nkeys, key)
            if np.any(nkeys[np.minimum(at, nkeys.size - 1)] != key):
                raise ValueError("local dofs couple entries outside the pattern")
            return (base[at] + i * step[at] + k).astype(np.intp)
        pos = np.searchsorted(self.keys, rows * self.n + cols)
        if np.any(self.keys[np.minimum(pos, self.nnz - 1)] != rows * self.n + cols):
            raise ValueError("local dofs couple entries outside the pattern")
        return pos.astype(np.intp)

    def data(self, local: np.ndarray, extra: list[tuple[np.ndarray, np.ndarray]] = ()) -> np.ndarray:
        """CSR data from cell local matrices (m, d, d) plus (positions, values) pairs."""
        if extra:
            idx = np.concatenate([self.map] + [p for p, _ in extra])
            w = np.concatenate([local.ravel()] + [v.ravel() for _, v in extra])
            return np.bincount(idx, weights=w, minlength=self.nnz)
        return np.bincount(self.map, weights=local.ravel(), minlength=self.nnz)

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """The full (n, n) CSR matrix with ``data``."""
        # Copies: scipy shares index arrays, and in-place operations on the
        # returned matrix must not corrupt the cached pattern.
        return sp.csr_matrix((data, self.indices.copy(), self.indptr.copy()), shape=(self.n, self.n))

    def free_structure(self, free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """CSR structure of the block on the ``free`` dofs (sorted int array), cached per ``free``.

        Returns
        -------
        take : (nnz_free,) positions of the block's entries in the full data
        indices, indptr : int32 CSR structure of the block
        inverse : (nnz,) int64, the position of each full entry in the block's data (-1: dropped)
        """
        key = (free.size, hash(free.tobytes()))
        if key not in self._sub:
            new = np.full(self.n, -1, dtype=np.int64)
            new[free] = np.arange(free.size)
            col = new[self.indices]  # block column of each entry (-1: fixed)
            keep = col >= 0
            if free.size < self.n:  # and drop the rows of fixed dofs (a bool per entry; no row index array)
                keep &= np.repeat(new >= 0, np.diff(self.indptr))
            take = np.flatnonzero(keep)
            counts = np.diff(np.searchsorted(take, self.indptr))[free]  # kept entries per free row
            indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
            inverse = np.full(self.nnz, -1, dtype=np.int64)
            inverse[take] = np.arange(take.size)
            if len(self._sub) >= 4:
                self._sub.pop(next(iter(self._sub)))
            self._sub[key] = (take, col[take].astype(np.int32), indptr, inverse)
        return self._sub[key]

    def cell_positions(self, inverse: np.ndarray | None = None) -> np.ndarray:
        """Where each cell-matrix entry (the layout of ``map``) goes in a data array, int32, cached.

        ``inverse=None``: in the full pattern's data (``map`` itself); else
        ``inverse[map]``, the position in a free block's data (-1: dropped;
        ``inverse`` from :meth:`free_structure`). One gather per entry less
        for the compiled tangent, and half the bytes of ``map``.
        """
        key = None if inverse is None else id(inverse)
        cached = self._positions.get(key)
        if cached is None or cached[0] is not inverse:
            pos = (self.map if inverse is None else inverse[self.map]).astype(np.int32)
            if len(self._positions) >= 4:
                self._positions.pop(next(iter(self._positions)))
            cached = self._positions[key] = (inverse, pos)
        return cached[1]

    def restricted(self, data: np.ndarray, free: np.ndarray) -> sp.csr_matrix:
        """The block on the ``free`` dofs (sorted int array) of the full ``data``."""
        take, indices, indptr, _ = self.free_structure(free)
        return self.block_matrix(data[take], free)

    def block_matrix(self, block_data: np.ndarray, free: np.ndarray) -> sp.csr_matrix:
        """The CSR block on ``free`` from its own data (as laid out by :meth:`free_structure`)."""
        _, indices, indptr, _ = self.free_structure(free)
        m = free.size
        return sp.csr_matrix((block_data, indices.copy(), indptr.copy()), shape=(m, m))


def assemble_vector(cell_dofs: np.ndarray, local: np.ndarray, n: int) -> np.ndarray:
    """Sum local vectors (m, d) into a global vector (n,)."""
    return np.bincount(cell_dofs.ravel(), weights=local.ravel(), minlength=n)

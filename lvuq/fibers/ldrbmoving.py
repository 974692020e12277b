"""LDRB axes of one mesh topology at many vertex positions (shape studies).

A shape study solves the LV on the same cells with moved vertices, sample
after sample; LDRB (:mod:`lvuq.fibers.ldrb`) depends on the positions
through its two Laplace problems and the vertex gradients. :class:`MovingLDRB`
keeps what depends on the topology only - the Dirichlet sets, the oriented
BASE triangles, the stiffness pattern with its scatter map - and the sparse
LU factors of the last factored stiffness blocks. The Laplace problems of new
positions are solved by conjugate gradients preconditioned with those
factors, started from the previous solution; the stiffness of a shape a few
percent away is spectrally close, so CG needs a handful of iterations
(lv-medium, +-10 % shape parameters: 6-9) instead of a new factorisation.
When CG needs more than ``refactor_after`` iterations the block is
factored anew (and preconditions the next shapes).

The result is LDRB of the new positions, not the template's fibers carried
along: CG stops at a relative residual of ``rtol`` (1e-10), so phi and psi
agree with a direct solve to about that (``tests/test_shape_forward.py``),
and the template's own positions give :func:`lvuq.fibers.ldrb.ldrb` exactly
(its direct solutions are the starting factors).
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lvuq.errors import MeshError
from lvuq.fem.mesh import Mesh, facet_plane, orient_facets
from lvuq.fem.ordering import OrderedFactor, nested_dissection
from lvuq.fem.assembly import cell_inverses
from lvuq.fibers.fields import FiberField
from lvuq.fibers.ldrb import frames_from, laplace_dirichlet

__all__ = ["MovingLDRB"]

log = logging.getLogger(__name__)


def _p1_gradients(points: np.ndarray, cells: np.ndarray, inverses=None) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`lvuq.fem.scalar.p1_gradients` (hat-function gradients (m, 4, 3), signed volumes (m,)), by cofactors
    (``inverses``: :func:`~lvuq.fem.assembly.cell_inverses` of the points, when the caller has them)."""
    inv, det = inverses if inverses is not None else cell_inverses(points, cells)
    grads = np.empty((cells.shape[0], 4, 3))
    grads[:, 1:] = inv
    grads[:, 0] = -inv.sum(axis=1)
    return grads, det / 6.0


class _Block:
    """One Laplace problem: fixed vertices and values, the free block's positions in the stiffness data."""

    def __init__(self, n: int, fixed: np.ndarray, values: np.ndarray, indptr, indices):
        self.fixed, self.values = fixed, values
        self.free = np.setdiff1d(np.arange(n), fixed)
        is_free = np.zeros(n, dtype=bool)
        is_free[self.free] = True
        rows = np.repeat(np.arange(n), np.diff(indptr))
        keep_ff = is_free[rows] & is_free[indices]
        keep_fd = is_free[rows] & ~is_free[indices]
        new = np.full(n, -1)
        new[self.free] = np.arange(self.free.size)
        self.take_ff, self.take_fd = np.flatnonzero(keep_ff), np.flatnonzero(keep_fd)
        m = self.free.size
        self.ff = sp.csr_matrix((np.zeros(self.take_ff.size), new[indices[self.take_ff]],
                                 np.concatenate([[0], np.cumsum(np.bincount(new[rows[self.take_ff]], minlength=m))])),
                                shape=(m, m))
        full = np.zeros(n)
        full[fixed] = values
        self.rhs_of = (new[rows[self.take_fd]], full[indices[self.take_fd]])  # rows, fixed values per entry
        self.factor = None
        self.perm = None  # METIS ordering of the block, computed with the first factors
        self.u = None  # the last solution on the free vertices

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        A = self.ff.copy()
        A.data = data[self.take_ff]
        return A

    def refactor(self, A: sp.csr_matrix) -> None:
        if self.perm is None:
            self.perm = nested_dissection(A)
        self.factor = OrderedFactor(A, self.perm)

    def solve(self, data: np.ndarray, rtol: float, refactor_after: int) -> tuple[np.ndarray, int]:
        A = self.matrix(data)
        rows, vals = self.rhs_of
        b = -np.bincount(rows, weights=data[self.take_fd] * vals, minlength=A.shape[0])
        iterations = 0
        if self.factor is not None:
            count = [0]

            def callback(_):
                count[0] += 1

            M = spla.LinearOperator(A.shape, matvec=self.factor.solve)
            x, info = spla.cg(A, b, x0=self.u, rtol=rtol, atol=0.0, maxiter=refactor_after, M=M, callback=callback)
            iterations = count[0]
            if info == 0:
                self.u = x
                return x, iterations
            log.debug("LDRB Laplace: CG on old factors needed > %d iterations; refactoring", refactor_after)
        self.refactor(A)
        self.u = self.factor.solve(b)
        return self.u, iterations


class MovingLDRB:
    """LDRB axes (angles 0: e0, e1, e2 and phi, psi) of one topology at any vertex positions.

    Parameters
    ----------
    mesh
        The template: an LV mesh (cm) with BASE, ENDO, EPI, ENDOPT, EPIPT.
    rtol
        Relative residual at which CG stops.
    refactor_after
        CG iterations after which the stiffness block is factored anew.
    """

    def __init__(self, mesh: Mesh, rtol: float = 1e-10, refactor_after: int = 30):
        self.cells = np.asarray(mesh.cells)
        self.n = mesh.n_vertices
        self.rtol, self.refactor_after = float(rtol), int(refactor_after)
        endo_v = np.unique(mesh.facet_group("ENDO"))
        epi_v = np.unique(mesh.facet_group("EPI"))
        base_v = np.unique(mesh.facet_group("BASE"))
        if np.intersect1d(endo_v, epi_v).size:
            raise MeshError(f"{mesh.source}: ENDO and EPI share vertices; the transmural problem needs them apart")
        apex = np.union1d(mesh.vertex_group("ENDOPT"), mesh.vertex_group("EPIPT"))
        base_only = np.setdiff1d(base_v, apex)
        self.base = orient_facets({"BASE": mesh.facet_group("BASE")}, self.cells, self.n, mesh.source)["BASE"]
        # the P1 stiffness pattern and where each cell entry lands in its CSR data
        rows = np.repeat(self.cells, 4, axis=1).ravel()
        cols = np.tile(self.cells, (1, 4)).ravel()
        keys, self._map = np.unique(rows.astype(np.int64) * self.n + cols, return_inverse=True)
        self._indices = (keys % self.n).astype(np.int64)
        self._indptr = np.concatenate([[0], np.cumsum(np.bincount(keys // self.n, minlength=self.n))])
        self._nnz = keys.size
        self._phi = _Block(self.n, np.concatenate([endo_v, epi_v]),
                           np.concatenate([np.zeros(endo_v.size), np.ones(epi_v.size)]), self._indptr, self._indices)
        self._psi = _Block(self.n, np.concatenate([apex, base_only]),
                           np.concatenate([np.zeros(apex.size), np.ones(base_only.size)]), self._indptr, self._indices)
        self.iterations: list[int] = []  # CG iterations of the last call (phi, psi)
        self.axes(np.asarray(mesh.points, dtype=float), direct=True)

    def _stiffness_data(self, grads: np.ndarray, vol: np.ndarray) -> np.ndarray:
        local = np.einsum("cid,cjd->cij", grads * np.abs(vol)[:, None, None], grads, optimize=True)
        return np.bincount(self._map, weights=local.ravel(), minlength=self._nnz)

    def axes(self, points: np.ndarray, direct: bool = False, inverses=None) -> FiberField:
        """The LDRB axes at ``points`` (n_vertices, 3), cm (``direct``: new factors, no CG; ``inverses``:
        :func:`~lvuq.fem.assembly.cell_inverses` of the points, when the caller has them).

        Returns a :class:`~lvuq.fibers.fields.FiberField` with f, s, n = e0, e1, e2
        (as :func:`lvuq.fibers.ldrb.ldrb` builds before the rotation; apply
        :func:`lvuq.fibers.ldrb.with_angles`).
        """
        pts = np.asarray(points, dtype=float)
        grads, vol = _p1_gradients(pts, self.cells, inverses)
        data = self._stiffness_data(grads, vol)
        solutions = []
        self.iterations = []
        for block in (self._phi, self._psi):
            if direct:
                K = sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n, self.n))
                u = laplace_dirichlet(K, block.fixed, block.values)
                block.factor = None
                block.u = u[block.free]
                solutions.append(u)
                self.iterations.append(0)
                continue
            x, its = block.solve(data, self.rtol, self.refactor_after)
            u = np.empty(self.n)
            u[block.fixed], u[block.free] = block.values, x
            solutions.append(u)
            self.iterations.append(its)
        if direct:  # factors of this block for the CG of the next positions
            for block in (self._phi, self._psi):
                block.refactor(block.matrix(data))
        phi, psi = solutions
        _, axis = facet_plane(pts, self.base)
        e0, e1, e2 = frames_from(pts, self.cells, phi, psi, axis, (grads, vol))
        return FiberField(f=e0, s=e1, n=e2, transmural=e2, longitudinal=e1, circumferential=e0, phi=phi, psi=psi)

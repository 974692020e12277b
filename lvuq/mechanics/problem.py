"""One configuration of the quasi-static hyperelastic problem.

Find u with ``F = I + grad u`` such that for all admissible v::

    int_D P(F) : grad v dX                       (material law, :mod:`lvuq.mechanics.laws`)
  + int_Gp  p J F^-T N . v dA                    (follower pressure, :class:`Pressure`)
  + int_Gp  p N . v dA                           (dead-load pressure, ``follower=False``)
  + int_Gr  k u . v dA                           (Robin spring, :class:`Robin`)
  = 0,

with u prescribed on :class:`Dirichlet` components, or its normal component
``u . N = 0`` on a planar facet group (``Dirichlet(..., normal=True)``). The
follower traction on the current surface is ``-p n da = -p J F^-T N dA`` (N
the outward unit normal of the body), so a positive p on a cavity wall
inflates the cavity; a dead load acts with ``-p N dA`` on the reference
surface. ``load_factor`` scales the pressures and the Dirichlet values.

Normal constraints are imposed by a nodal change of basis ``u = T w`` (at
each constrained node an orthonormal basis whose first vectors span the
constrained directions; :class:`~lvuq.fem.boundary.NodalBasis`): Newton
solves ``T^T r(T w) = 0`` on the free components of w with the tangent
``T^T K T``, so constrained dofs are eliminated exactly, as for component
constraints. ``free`` and ``fixed`` index w; without normal constraints
``T = I`` and w = u.

The material frame (f, s, n) is given as P1 vertex fields, interpolated to
the quadrature points and renormalised there by Gram-Schmidt (f keeps its
direction, s is made orthogonal to f, n to both; the frame keeps its
handedness).

Element kernels: ``kernels="numba"`` (the default when numba is installed,
:mod:`lvuq.mechanics.kernels`) or ``"numpy"`` (the reference,
:mod:`lvuq.mechanics.kernels_numpy`); the environment variable
``LVUQ_KERNELS`` sets the default.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from lvuq.errors import InputError
from lvuq.fem.assembly import Space, assemble_vector
from lvuq.fem.boundary import FacetSpace, normal_constraint_basis, plane_normal
from lvuq.fem.mesh import Mesh
from lvuq.mechanics import kernels_numpy as ref
from lvuq.mechanics.material import MaterialLaw, strain_energy
from lvuq.mechanics.kernels_assembly import choose_kernels, facet_data, residual_terms, robin_entries, tangent_terms

__all__ = ["Dirichlet", "Pressure", "Robin", "MechanicsProblem"]

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class Dirichlet:
    """Prescribed displacement components, or the normal component, on a facet group.

    Attributes
    ----------
    boundary : str
        Facet group name.
    components : tuple of int
        Which of x = 0, y = 1, z = 2 are prescribed (ignored with ``normal``).
    value : float or callable
        Displacement (cm): a number for all listed components, or a function
        of the node coordinates (k, 3) returning (k, 3) displacements (only the
        listed components are used). Scaled by the load factor. Must be 0
        with ``normal``.
    normal : bool
        Constrain ``u . N = 0`` instead, N the unit normal of the group, which
        must be planar (:data:`lvuq.fem.boundary.PLANE_TOLERANCE`); the
        tangential components stay free.
    """

    boundary: str
    components: tuple[int, ...] = (0, 1, 2)
    value: float | Callable[[np.ndarray], np.ndarray] = 0.0
    normal: bool = False


@dataclass(frozen=True)
class Pressure:
    """Pressure (kPa) on a facet group; positive pushes along -N (inflates a cavity).

    ``follower=True`` (default): acts on the current surface (``-p J F^-T N dA``);
    ``follower=False``: a dead load ``-p N dA`` on the reference surface.
    """

    boundary: str
    value: float
    follower: bool = True


@dataclass(frozen=True)
class Robin:
    """Spring of stiffness ``stiffness`` (kPa/cm) on the displacement: traction ``-k u``."""

    boundary: str
    stiffness: float


def _frame(f: np.ndarray, s: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gram-Schmidt at quadrature points: (..., 3) x3 -> frame (..., 3, 3) with columns f, s, n, and det sign."""
    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    f = unit(f)
    s = unit(s - np.sum(s * f, axis=-1, keepdims=True) * f)
    n = unit(n - np.sum(n * f, axis=-1, keepdims=True) * f - np.sum(n * s, axis=-1, keepdims=True) * s)
    R = np.stack([f, s, n], axis=-1)
    det = np.sign(np.einsum("...i,...i->...", np.cross(f, s), n))
    return R, det


def _frames(space: Space, fields: np.ndarray, kernels: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fiber frames (m, q, 3, 3), their determinants' signs (m, q) and the basis gradients in them
    (m, q, nb, 3) from the vertex fields f, s, n side by side (n_vertices, 9): one compiled pass
    (:func:`lvuq.mechanics.kernels.fiber_frame`, 1.0 ms instead of 5.6 on lv-medium P1: a sample's
    problem is built anew for its fiber angles), or numpy."""
    if kernels == "numba":
        from lvuq.fem.elements import element
        from lvuq.mechanics.kernels import fiber_frame

        m, q, nb = space.grads.shape[:3]
        frame, det, grads = np.empty((m, q, 3, 3)), np.empty((m, q)), np.empty((m, q, nb, 3))
        fiber_frame(np.ascontiguousarray(fields, dtype=float), np.ascontiguousarray(space.mesh.cells),
                    np.ascontiguousarray(element("P1").values(space.rule.points)),
                    np.ascontiguousarray(space.grads), frame, det, grads)
        return frame, det, grads
    at_points = space.interpolate_p1(fields)  # the three fields at once: (m, q, 9)
    frame, det = _frame(*(at_points[..., 3 * i:3 * i + 3] for i in range(3)))
    frame = np.ascontiguousarray(frame)
    grads = np.ascontiguousarray(np.matmul(space.grads, frame))  # einsum is slower
    return frame, np.ascontiguousarray(det, dtype=float), grads


class MechanicsProblem:
    """Residual, Jacobian and post-processing of one hyperelastic configuration.

    Parameters
    ----------
    mesh
        Tetrahedral mesh with the named facet groups used by ``bcs``.
    material
        A material law (:mod:`lvuq.mechanics.laws`: Guccione, Holzapfel-Ogden, neo-Hookean).
    fibers
        ``(f, s, n)``: P1 vertex fields (n_vertices, 3) each, or constant (3,)
        vectors.
    element
        ``"P1"`` or ``"P2"``.
    bcs
        :class:`Dirichlet`, :class:`Pressure` and :class:`Robin` conditions.
    quadrature_degree
        Cell rule degree (default 1 for P1, 2 for P2).
    space
        A prebuilt :class:`~lvuq.fem.assembly.Space` of the same mesh and
        element to reuse (sparsity pattern, gradients, facet data) across problems.
    kernels
        ``"auto"`` (numba when installed, unless ``LVUQ_KERNELS`` says otherwise),
        ``"numba"`` or ``"numpy"`` (the reference implementation).
    """

    def __init__(
        self,
        mesh: Mesh,
        material: MaterialLaw,
        fibers: Sequence[np.ndarray],
        element: str = "P1",
        bcs: Sequence[Dirichlet | Pressure | Robin] = (),
        quadrature_degree: int | None = None,
        space: Space | None = None,
        kernels: str = "auto",
    ):
        if space is None:
            space = Space(mesh, element, quadrature_degree)
        elif space.mesh is not mesh or space.element.name != element:
            raise InputError(f"MechanicsProblem: the given space is on another mesh or element ({space.element.name}, wanted {element})")
        if not isinstance(material, MaterialLaw):
            raise InputError(f"MechanicsProblem: material must be a material law (lvuq.mechanics.laws), "
                             f"got {type(material).__name__}")
        self.mesh, self.material, self.space = mesh, material, space
        self.element = element
        self.kernels = choose_kernels(kernels)
        nv = mesh.n_vertices
        if len(fibers) != 3:
            raise InputError(f"MechanicsProblem: fibers must be (f, s, n), got {len(fibers)} fields")
        fields = []
        for name, v in zip("fsn", fibers):
            v = np.asarray(v, dtype=float)
            if v.shape == (3,):
                v = np.broadcast_to(v, (nv, 3))
            if v.shape != (nv, 3):
                raise InputError(f"MechanicsProblem: fiber field {name} has shape {v.shape}; expected ({nv}, 3) or (3,)")
            fields.append(v)
        self.frame, self.frame_det, self.local_grads = _frames(space, np.concatenate(fields, axis=1), self.kernels)
        self.timers = {"assembly": 0.0}
        self._kept_residual: tuple | None = None  # (load factor, w, result) of keep_residual
        self._setup_bcs(list(bcs))

    # ------------------------------------------------------------------ setup
    def _setup_bcs(self, bcs: list) -> None:
        space, mesh = self.space, self.mesh
        n = space.n_dofs
        self.pressures: list[tuple[FacetSpace, float, bool]] = []
        self._pressure_pos: list[np.ndarray] = []
        self.robins: list[tuple[FacetSpace, float]] = []
        self.dirichlet: list[Dirichlet] = []
        values = np.zeros(n)
        mask = np.zeros(n, dtype=bool)
        normals = []
        robin = []
        for bc in bcs:
            if isinstance(bc, Dirichlet):
                tri = mesh.facet_group(bc.boundary)
                key = ("facet_nodes", bc.boundary, tri.shape, hash(np.ascontiguousarray(tri).tobytes()))
                nodes = space.topology_cache.get(key)
                if nodes is None:
                    nodes = space.topology_cache[key] = space.facet_nodes(tri)
                if bc.normal:
                    if callable(bc.value) or float(bc.value) != 0.0:
                        raise InputError(f"Dirichlet on {bc.boundary!r}: normal=True constrains u . N = 0; value must be 0")
                    normals.append((bc.boundary, nodes, plane_normal(facet_data(space, bc.boundary, tri)[0], bc.boundary)))
                    self.dirichlet.append(bc)
                    continue
                comps = tuple(int(c) for c in np.atleast_1d(bc.components))
                if not comps or any(c not in (0, 1, 2) for c in comps):
                    raise InputError(f"Dirichlet on {bc.boundary!r}: components {bc.components!r} not allowed; use a subset of 0, 1, 2")
                if callable(bc.value):
                    val = np.asarray(bc.value(space.node_points[nodes]), dtype=float).reshape(len(nodes), 3)
                else:
                    val = np.full((len(nodes), 3), float(bc.value))
                for c in comps:
                    values[3 * nodes + c] = val[:, c]  # later conditions win on shared dofs
                    mask[3 * nodes + c] = True
                self.dirichlet.append(bc)
            elif isinstance(bc, Pressure):
                fs, pos = facet_data(space, bc.boundary, mesh.facet_group(bc.boundary))
                self.pressures.append((fs, float(bc.value), bool(bc.follower)))
                self._pressure_pos.append(pos)
            elif isinstance(bc, Robin):
                if not bc.stiffness >= 0:
                    raise InputError(f"Robin on {bc.boundary!r}: stiffness {bc.stiffness!r} not allowed; must be >= 0")
                fs, _ = facet_data(space, bc.boundary, mesh.facet_group(bc.boundary))
                self.robins.append((fs, float(bc.stiffness)))
                robin.append((bc.boundary, fs, float(bc.stiffness)))
            else:
                raise InputError(f"boundary condition {bc!r} not known; use Dirichlet, Pressure or Robin")
        self.basis, mask = normal_constraint_basis(normals, mask, values)
        if self.basis is not None:
            values.reshape(-1, 3)[self.basis.nodes] = 0.0
        self.fixed = np.flatnonzero(mask)
        self.free = np.flatnonzero(~mask)
        self._fixed_values = values[self.fixed]
        self._robin = None  # (positions in the pattern data, values, matrix, |matrix|)
        if robin:  # the springs' sum, cached on the space: the same for every problem of a sweep
            key = ("robin sum", tuple((name, id(fs), k) for name, fs, k in robin))
            if key not in space.cache:
                entries = [robin_entries(space, name, fs, k) for name, fs, k in robin]
                keys, inv = np.unique(np.concatenate([p for p, _ in entries]), return_inverse=True)
                vals = np.bincount(inv, weights=np.concatenate([v for _, v in entries]))
                rows, cols = space.pattern.rows_cols(keys)
                R = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
                space.cache[key] = (keys, vals, R, abs(R))
            self._robin = space.cache[key]
        self._robin_matrix = None if self._robin is None else self._robin[2]

    @property
    def n_dofs(self) -> int:
        return self.space.n_dofs

    # ---------------------------------------------------------- constraints
    def to_basis(self, u: np.ndarray) -> np.ndarray:
        """Displacement u (n,) -> coordinates w = T^T u of the constraint basis (a copy; w = u without normal constraints)."""
        return np.array(u, dtype=float, copy=True) if self.basis is None else self.basis.to_basis(u)

    def from_basis(self, w: np.ndarray) -> np.ndarray:
        """Coordinates w (n,) -> displacement u = T w (a copy)."""
        return np.array(w, dtype=float, copy=True) if self.basis is None else self.basis.from_basis(w)

    def dirichlet_values(self, load_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Prescribed dofs of w and their values (cm) at ``load_factor``."""
        return self.fixed, load_factor * self._fixed_values

    def apply_dirichlet(self, u: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """A copy of the displacement ``u`` with the prescribed values (and zero normal components) at ``load_factor``."""
        w = self.to_basis(u)
        w[self.fixed] = load_factor * self._fixed_values
        return self.from_basis(w) if self.basis is not None else w

    def near_null_space(self) -> np.ndarray:
        """Rigid-body modes in the constraint basis on the free dofs, (n_free, 6) (for AMG)."""
        from lvuq.mechanics.linsolve import rigid_body_modes

        B = rigid_body_modes(self.space.node_points)
        if self.basis is not None:
            B = np.column_stack([self.basis.to_basis(B[:, j]) for j in range(B.shape[1])])
        return B[self.free]

    # -------------------------------------------------------------- kinematics
    def deformation_gradient(self, u: np.ndarray) -> np.ndarray:
        """F at the cell quadrature points, (m, q, 3, 3)."""
        U = u[self.space.cell_dofs].reshape(self.mesh.n_cells, -1, 3)
        return np.eye(3) + np.einsum("cai,cqad->cqid", U, self.space.grads, optimize=True)

    def _local_F(self, u: np.ndarray) -> np.ndarray:
        return ref._local_F(u, self.space.cell_dofs, self.frame, self.local_grads)

    # ------------------------------------------------------------ residual etc.
    def residual(self, u: np.ndarray, load_factor: float = 1.0, magnitude: bool = False):
        """Residual vector (n_dofs,) of the displacement u: nodal forces in kPa cm^2.

        With ``magnitude=True`` also the assembled absolute values of the
        element and facet contributions (n_dofs,), the scale of the rounding
        error of the sums (the round-off floor of :mod:`lvuq.mechanics.newton`).
        """
        t0 = time.perf_counter()
        u = np.ascontiguousarray(u, dtype=float)
        r, r_abs = residual_terms(self, u, load_factor, magnitude)
        if self._robin is not None:
            r += self._robin[2] @ u
            if magnitude:
                r_abs += self._robin[3] @ np.abs(u)
        self.timers["assembly"] += time.perf_counter() - t0
        return (r, r_abs) if magnitude else r

    def basis_residual(self, w: np.ndarray, load_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """``(T^T r(T w), |T|^T r_abs)`` in the constraint basis (what Newton solves on the free dofs).

        A residual handed to :meth:`keep_residual` for the same ``w`` and load
        factor is returned instead of assembled again, once.
        """
        kept = self._kept_residual
        if kept is not None and kept[0] == load_factor and np.array_equal(kept[1], w):
            self._kept_residual = None
            return kept[2]
        if self.basis is None:
            return self.residual(w, load_factor, magnitude=True)
        r, r_abs = self.residual(self.basis.from_basis(w), load_factor, magnitude=True)
        return self.basis.to_basis(r), self.basis.abs_to_basis(r_abs)

    def keep_residual(self, w: np.ndarray, load_factor: float, result: tuple[np.ndarray, np.ndarray]) -> None:
        """Keep ``result``, this problem's :meth:`basis_residual` of ``w`` at ``load_factor``, for its next
        call with the same ``w`` (one residual less where a start was chosen by its residual,
        :func:`lvuq.lv.model.best_start`, and Newton then starts from it). One residual is kept, until it
        is used or another is kept; a problem's data do not change once it is built, so it stays valid."""
        self._kept_residual = (float(load_factor), np.array(w, dtype=float, copy=True), result)

    def jacobian_data(self, u: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """CSR data of the consistent tangent dR/du on ``space.pattern`` (displacement basis)."""
        t0 = time.perf_counter()
        data = tangent_terms(self, np.ascontiguousarray(u, dtype=float), load_factor)
        if self._robin is not None:
            data[self._robin[0]] += self._robin[1]
        self.timers["assembly"] += time.perf_counter() - t0
        return data

    def jacobian(self, u: np.ndarray, load_factor: float = 1.0, free: np.ndarray | None = None) -> sp.csr_matrix:
        """Consistent tangent of the displacement ``u`` (CSR).

        ``free=None``: the whole dR/du. With ``free`` (dofs of w, usually
        ``self.free``): the block of ``T^T (dR/du) T`` on them, which is
        ``(dR/du)[free, free]`` without normal constraints.
        """
        pattern = self.space.pattern
        if free is None:
            return pattern.matrix(self.jacobian_data(u, load_factor))
        free = np.asarray(free)
        if self.basis is not None or self.kernels != "numba":
            data = self.jacobian_data(u, load_factor)
            if self.basis is not None:
                self.basis.transform_matrix_data(data, pattern.indptr, pattern.indices)
            return pattern.restricted(data, free)
        t0 = time.perf_counter()
        take, _, _, inverse = pattern.free_structure(free)
        data = tangent_terms(self, np.ascontiguousarray(u, dtype=float), load_factor, inverse, take.size)
        if self._robin is not None:
            at = inverse[self._robin[0]]
            data[at[at >= 0]] += self._robin[1][at >= 0]
        self.timers["assembly"] += time.perf_counter() - t0
        return pattern.block_matrix(data, free)

    def energy(self, u: np.ndarray) -> float:
        """Stored energy of the conservative terms: material + Robin + dead loads (kPa cm^3)."""
        F = self.deformation_gradient(u)
        psi = strain_energy(self.material, F, self.frame)
        e = float(np.sum(self.space.dx * psi))
        if self._robin_matrix is not None:
            e += 0.5 * float(u @ (self._robin_matrix @ u))
        for fs, p, follower in self.pressures:
            if not follower:
                e += float(u @ assemble_vector(fs.dofs, ref.facet_residual(fs, u, p, False), self.n_dofs))
        return e

    # --------------------------------------------------------- post-processing
    def vertex_displacement(self, u: np.ndarray) -> np.ndarray:
        """Displacement at the mesh vertices (n_vertices, 3), cm."""
        return self.space.vertex_values(u).copy()

    def _cell_mean(self, q: np.ndarray) -> np.ndarray:
        w = self.space.dx / self.space.dx.sum(axis=1, keepdims=True)
        return np.einsum("cq,cq...->c...", w, q)

    def cell_J(self, u: np.ndarray) -> np.ndarray:
        """Volume ratio J = det F per cell (mean over quadrature points), (m,)."""
        return self._cell_mean(np.linalg.det(self.deformation_gradient(u)))

    def cauchy_stress(self, u: np.ndarray) -> np.ndarray:
        """Cauchy stress sigma = J^-1 P F^T per cell (mean over quadrature points), (m, 3, 3), kPa."""
        F = self.deformation_gradient(u)
        Pl, _ = self.material.local_response(self._local_F(u), self.frame_det, tangent=False)
        P = Pl @ np.swapaxes(self.frame, -1, -2)
        sigma = P @ np.swapaxes(F, -1, -2) / np.linalg.det(F)[..., None, None]
        return self._cell_mean(sigma)

    def fiber_stress(self, u: np.ndarray) -> np.ndarray:
        """Cauchy stress along the current fiber direction ``f_c = F f / |F f|`` per cell, (m,), kPa."""
        F = self.deformation_gradient(u)
        fc = np.einsum("cqij,cqj->cqi", F, self.frame[..., 0])
        fc /= np.linalg.norm(fc, axis=-1, keepdims=True)
        Pl, _ = self.material.local_response(self._local_F(u), self.frame_det, tangent=False)
        P = Pl @ np.swapaxes(self.frame, -1, -2)
        sigma = P @ np.swapaxes(F, -1, -2) / np.linalg.det(F)[..., None, None]
        return self._cell_mean(np.einsum("cqi,cqij,cqj->cq", fc, sigma, fc))

    def probe(self, u: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Displacement (k, 3) at reference points (k, 3); see :mod:`lvuq.fem.locate`."""
        from lvuq.fem.locate import evaluate, locate

        return evaluate(self.space, u, locate(self.mesh, points))

    def deformed_points(self, u: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Deformed positions x = X + u(X) of reference points (k, 3), cm."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        return points + self.probe(u, points)

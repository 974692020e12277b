"""One configuration of the quasi-static hyperelastic problem.

Find u with ``F = I + grad u`` such that for all admissible v

    int_D P(F) : grad v dX                       (Guccione material)
  + int_Gp  p J F^-T N . v dA                    (follower pressure, :class:`Pressure`)
  + int_Gr  k u . v dA                           (Robin spring, :class:`Robin`)
  = 0,

with u prescribed on :class:`Dirichlet` components. The pressure traction on
the current surface is ``-p n da = -p J F^-T N dA`` (N the outward unit normal
of the body), so a positive p on a cavity wall inflates the cavity.
``load_factor`` scales the pressures and the Dirichlet values.

The material frame (f, s, n) is given as P1 vertex fields, interpolated to
the quadrature points and renormalised there by Gram-Schmidt (f keeps its
direction, s is made orthogonal to f, n to both; the frame keeps its
handedness).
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
from lvuq.fem.boundary import FacetSpace
from lvuq.fem.mesh import Mesh
from lvuq.mechanics.guccione import Guccione, cofactor, local_response, strain_energy

__all__ = ["Dirichlet", "Pressure", "Robin", "MechanicsProblem"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Dirichlet:
    """Prescribed displacement components on a facet group.

    Attributes
    ----------
    boundary : str
        Facet group name.
    components : tuple of int
        Which of x = 0, y = 1, z = 2 are prescribed.
    value : float or callable
        Displacement (cm): a number for all listed components, or a function
        of the node coordinates (k, 3) returning (k, 3) displacements (only the
        listed components are used). Scaled by the load factor.
    """

    boundary: str
    components: tuple[int, ...] = (0, 1, 2)
    value: float | Callable[[np.ndarray], np.ndarray] = 0.0


@dataclass(frozen=True)
class Pressure:
    """Follower pressure (kPa) on a facet group; positive pushes along -N (inflates a cavity)."""

    boundary: str
    value: float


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


def _element_stiffness(t, G: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Cell tangent matrices (m, 3 nb, 3 nb) from the low-rank tangent terms.

    ``K[a i, b k] = sum_q dx G_aJ Al_iJkN G_bN`` with G (m, q, nb, 3) the
    gradients in the fiber frame; each term of
    :class:`~lvuq.mechanics.guccione.TangentTerms` contracts to small
    batched matrix products instead of a 4th-order tensor:
    ``(a, i) x (b, k)`` outer products for U1 V1 and Z Z, ``(a, k) x (b, i)``
    ones for U2 V2 (transposed once), and ``delta_ik G D G^T``.
    """
    m, q, nb, _ = G.shape
    Gr = G[:, :, None]  # (m, q, 1, nb, 3)
    w = dx[:, :, None, None, None]
    Gt = G.transpose(0, 1, 3, 2)[:, :, :, None, :, None]  # [J, a] -> (m, q, J, 1, nb, 1)
    # the weight goes on the small factors (U1, Z) of the left side only
    Y1u = (Gr @ np.swapaxes(w * t.U1, -1, -2)).reshape(m, -1, 3 * nb)
    Y1v = (Gr @ np.swapaxes(t.V1, -1, -2)).reshape(m, -1, 3 * nb)
    # Z term: L[J, I][a, i] = G_aJ Z[J, I]_i
    Lw = (Gt * (dx[:, :, None, None, None] * t.Z)[:, :, :, :, None, :]).reshape(m, -1, 3 * nb)
    L = (Gt * t.Z[:, :, :, :, None, :]).reshape(m, -1, 3 * nb)
    K = np.swapaxes(Y1u, 1, 2) @ Y1v
    K += np.swapaxes(Lw, 1, 2) @ L
    Pu = (Gr @ np.swapaxes(t.U2, -1, -2)).reshape(m, -1, 3 * nb)
    Pv = (w * (Gr @ np.swapaxes(t.V2, -1, -2))).reshape(m, -1, 3 * nb)
    K2 = (np.swapaxes(Pv, 1, 2) @ Pu).reshape(m, nb, 3, nb, 3)  # [a, k, b, i]
    K = K.reshape(m, nb, 3, nb, 3)
    K += K2.transpose(0, 1, 4, 3, 2)
    GD = (dx[:, :, None, None] * G) @ t.D  # (m, q, nb, 3)
    Gd = np.einsum("cqaJ,cqbJ->cab", GD, G) if q > 1 else GD[:, 0] @ np.swapaxes(G[:, 0], 1, 2)
    for i in range(3):
        K[:, :, i, :, i] += Gd
    return K.reshape(m, 3 * nb, 3 * nb)


class MechanicsProblem:
    """Residual, Jacobian and post-processing of one hyperelastic configuration.

    Parameters
    ----------
    mesh
        Tetrahedral mesh with the named facet groups used by ``bcs``.
    material
        Guccione parameters.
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
        element to reuse (sparsity pattern, gradients) across problems.
    """

    def __init__(
        self,
        mesh: Mesh,
        material: Guccione,
        fibers: Sequence[np.ndarray],
        element: str = "P1",
        bcs: Sequence[Dirichlet | Pressure | Robin] = (),
        quadrature_degree: int | None = None,
        space: Space | None = None,
    ):
        if space is None:
            space = Space(mesh, element, quadrature_degree)
        elif space.mesh is not mesh or space.element.name != element:
            raise InputError(f"MechanicsProblem: the given space is on another mesh or element ({space.element.name}, wanted {element})")
        if not isinstance(material, Guccione):
            raise InputError(f"MechanicsProblem: material must be a Guccione, got {type(material).__name__}")
        self.mesh, self.material, self.space = mesh, material, space
        self.element = element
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
            fields.append(space.interpolate_p1(v))
        self.frame, self.frame_det = _frame(*fields)  # (m, q, 3, 3), (m, q)
        self.local_grads = np.einsum("cqad,cqdb->cqab", space.grads, self.frame, optimize=True)
        self.timers = {"assembly": 0.0}
        self._setup_bcs(list(bcs))

    # ------------------------------------------------------------------ setup
    def _setup_bcs(self, bcs: list) -> None:
        space, mesh = self.space, self.mesh
        self.pressures: list[tuple[FacetSpace, float]] = []
        self.robins: list[tuple[FacetSpace, float]] = []
        self.dirichlet: list[Dirichlet] = []
        dofs_l, vals_l = [], []
        for bc in bcs:
            if isinstance(bc, Dirichlet):
                comps = tuple(int(c) for c in np.atleast_1d(bc.components))
                if not comps or any(c not in (0, 1, 2) for c in comps):
                    raise InputError(f"Dirichlet on {bc.boundary!r}: components {bc.components!r} not allowed; use a subset of 0, 1, 2")
                nodes = space.facet_nodes(mesh.facet_group(bc.boundary))
                if callable(bc.value):
                    val = np.asarray(bc.value(space.node_points[nodes]), dtype=float).reshape(len(nodes), 3)
                else:
                    val = np.full((len(nodes), 3), float(bc.value))
                for c in comps:
                    dofs_l.append(3 * nodes + c)
                    vals_l.append(val[:, c])
                self.dirichlet.append(bc)
            elif isinstance(bc, Pressure):
                self.pressures.append((FacetSpace(space, mesh.facet_group(bc.boundary)), float(bc.value)))
            elif isinstance(bc, Robin):
                if not bc.stiffness >= 0:
                    raise InputError(f"Robin on {bc.boundary!r}: stiffness {bc.stiffness!r} not allowed; must be >= 0")
                self.robins.append((FacetSpace(space, mesh.facet_group(bc.boundary)), float(bc.stiffness)))
            else:
                raise InputError(f"boundary condition {bc!r} not known; use Dirichlet, Pressure or Robin")
        n = space.n_dofs
        values = np.zeros(n)
        mask = np.zeros(n, dtype=bool)
        if dofs_l:
            d, v = np.concatenate(dofs_l), np.concatenate(vals_l)
            values[d] = v  # later conditions win on shared dofs
            mask[d] = True
        self.fixed = np.flatnonzero(mask)
        self.free = np.flatnonzero(~mask)
        self._fixed_values = values[self.fixed]
        self._pressure_pos = [space.pattern.locate(fs.dofs) for fs, _ in self.pressures]
        # Robin: constant matrix, assembled once.
        self._robin_pos, self._robin_local = [], []
        rows, cols, data = [], [], []
        for fs, k in self.robins:
            mass = np.einsum("fqa,fqb,fq->fab", fs.values, fs.values, fs.da)  # (nf, nb, nb)
            nb = mass.shape[1]
            local = k * np.einsum("fab,ij->faibj", mass, np.eye(3)).reshape(-1, 3 * nb, 3 * nb)
            self._robin_pos.append(space.pattern.locate(fs.dofs))
            self._robin_local.append(local)
            rows.append(np.repeat(fs.dofs, 3 * nb, axis=1).ravel())
            cols.append(np.tile(fs.dofs, (1, 3 * nb)).ravel())
            data.append(local.ravel())
        self._robin_data = None
        for pos, local in zip(self._robin_pos, self._robin_local):
            d = np.bincount(pos, weights=local.ravel(), minlength=space.pattern.nnz)
            self._robin_data = d if self._robin_data is None else self._robin_data + d
        if rows:
            self._robin_matrix = sp.csr_matrix(
                (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
            )
        else:
            self._robin_matrix = None

    @property
    def n_dofs(self) -> int:
        return self.space.n_dofs

    def dirichlet_values(self, load_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Prescribed dofs and their values (cm) at ``load_factor``."""
        return self.fixed, load_factor * self._fixed_values

    def apply_dirichlet(self, u: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """A copy of ``u`` with the prescribed values at ``load_factor``."""
        u = np.array(u, dtype=float, copy=True)
        u[self.fixed] = load_factor * self._fixed_values
        return u

    # -------------------------------------------------------------- kinematics
    def _local_F(self, u: np.ndarray) -> np.ndarray:
        U = u[self.space.cell_dofs].reshape(self.mesh.n_cells, -1, 3)
        return self.frame + np.einsum("cai,cqab->cqib", U, self.local_grads, optimize=True)

    def deformation_gradient(self, u: np.ndarray) -> np.ndarray:
        """F at the cell quadrature points, (m, q, 3, 3)."""
        U = u[self.space.cell_dofs].reshape(self.mesh.n_cells, -1, 3)
        return np.eye(3) + np.einsum("cai,cqad->cqid", U, self.space.grads, optimize=True)

    def _facet_F(self, fs: FacetSpace, u: np.ndarray) -> np.ndarray:
        U = u[fs.dofs].reshape(fs.dofs.shape[0], -1, 3)
        return np.eye(3) + np.einsum("fai,fqad->fqid", U, fs.grads, optimize=True)

    # ------------------------------------------------------------ residual etc.
    def residual(self, u: np.ndarray, load_factor: float = 1.0, magnitude: bool = False):
        """Residual vector (n_dofs,): nodal forces in kPa cm^2.

        With ``magnitude=True`` also the assembled absolute values of the
        element and facet contributions (n_dofs,), the scale of the rounding
        error of the sums (the round-off floor of :mod:`lvuq.mechanics.newton`).
        """
        t0 = time.perf_counter()
        space = self.space
        n = space.n_dofs
        Pl, _ = local_response(self.material, self._local_F(u), self.frame_det, tangent=False)
        local = np.einsum("cq,cqib,cqab->cai", space.dx, Pl, self.local_grads, optimize=True)
        r = assemble_vector(space.cell_dofs, local, n)
        r_abs = assemble_vector(space.cell_dofs, np.abs(local), n) if magnitude else None
        for fs, p in self.pressures:
            t = np.einsum("fqiJ,fqJ->fqi", cofactor(self._facet_F(fs, u)), fs.normal_da)
            loc = (p * load_factor) * np.einsum("fqa,fqi->fai", fs.values, t)
            r += assemble_vector(fs.dofs, loc, n)
            if magnitude:
                r_abs += assemble_vector(fs.dofs, np.abs(loc), n)
        if self._robin_matrix is not None:
            r += self._robin_matrix @ u
            if magnitude:
                r_abs += abs(self._robin_matrix) @ np.abs(u)
        self.timers["assembly"] += time.perf_counter() - t0
        return (r, r_abs) if magnitude else r

    def jacobian_data(self, u: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """CSR data of the consistent tangent on ``space.pattern``."""
        t0 = time.perf_counter()
        space = self.space
        _, terms = local_response(self.material, self._local_F(u), self.frame_det, tangent=True)
        local = _element_stiffness(terms, self.local_grads, space.dx)
        data = space.pattern.data(local)
        if self._robin_data is not None:
            data += self._robin_data
        for (fs, p), pos in zip(self.pressures, self._pressure_pos):
            # d(cof F N)_i / dF_jK = eps_ijk eps_JKL F_kL N_J; contracted with grad v_b:
            # H[i, j, b] = eps_ijk T[k, b],  T[k, b] = sum_K (eps_JKL F_kL N_J) g_bK
            F = self._facet_F(fs, u)
            N = fs.normal_da
            nx = np.zeros(N.shape[:-1] + (3, 3))  # nx[K, L] = eps_JKL N_J
            nx[..., 1, 2], nx[..., 2, 1] = N[..., 0], -N[..., 0]
            nx[..., 2, 0], nx[..., 0, 2] = N[..., 1], -N[..., 1]
            nx[..., 0, 1], nx[..., 1, 0] = N[..., 2], -N[..., 2]
            T = (F @ np.swapaxes(nx, -1, -2)) @ np.swapaxes(fs.grads, -1, -2)  # (f, q, k, nb)
            H = np.zeros(T.shape[:2] + (3, 3, T.shape[-1]))
            H[..., 0, 1, :], H[..., 1, 0, :] = T[..., 2, :], -T[..., 2, :]
            H[..., 1, 2, :], H[..., 2, 1, :] = T[..., 0, :], -T[..., 0, :]
            H[..., 2, 0, :], H[..., 0, 2, :] = T[..., 1, :], -T[..., 1, :]
            loc = (p * load_factor) * np.einsum("fqa,fqijb->faibj", fs.values, H, optimize=True)
            data += np.bincount(pos, weights=loc.ravel(), minlength=space.pattern.nnz)
        self.timers["assembly"] += time.perf_counter() - t0
        return data

    def jacobian(self, u: np.ndarray, load_factor: float = 1.0, free: np.ndarray | None = None) -> sp.csr_matrix:
        """Consistent tangent dR/du (CSR), the whole matrix or its block on ``free`` dofs."""
        data = self.jacobian_data(u, load_factor)
        if free is None:
            return self.space.pattern.matrix(data)
        return self.space.pattern.restricted(data, np.asarray(free))

    def energy(self, u: np.ndarray) -> float:
        """Stored energy of the conservative terms: material + Robin (kPa cm^3)."""
        F = self.deformation_gradient(u)
        psi = strain_energy(self.material, F, self.frame)
        e = float(np.sum(self.space.dx * psi))
        if self._robin_matrix is not None:
            e += 0.5 * float(u @ (self._robin_matrix @ u))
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
        Pl, _ = local_response(self.material, self._local_F(u), self.frame_det, tangent=False)
        P = Pl @ np.swapaxes(self.frame, -1, -2)
        sigma = P @ np.swapaxes(F, -1, -2) / np.linalg.det(F)[..., None, None]
        return self._cell_mean(sigma)

    def fiber_stress(self, u: np.ndarray) -> np.ndarray:
        """Cauchy stress along the current fiber direction f_c = F f / |F f| per cell, (m,), kPa."""
        F = self.deformation_gradient(u)
        fc = np.einsum("cqij,cqj->cqi", F, self.frame[..., 0])
        fc /= np.linalg.norm(fc, axis=-1, keepdims=True)
        Pl, _ = local_response(self.material, self._local_F(u), self.frame_det, tangent=False)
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

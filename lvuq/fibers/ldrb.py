"""Laplace-Dirichlet rule-based (LDRB) fibers for the LV (Bayer et al. 2012).

Two P1 Laplace problems on the wall, Dirichlet conditions by elimination,
natural (zero-flux) conditions elsewhere:

- psi, apex to base: psi = 0 at the apex points ENDOPT and EPIPT, psi = 1 on
  the BASE vertices. Fixing both apex points (not only the epicardial one)
  keeps grad psi closer to the wall's tangent planes within ~1 cm of the
  axis (lv-medium: mean tilt of e1 out of the surface there 13 / 7.5 degrees
  on ENDO / EPI, against 16 / 16 degrees with EPIPT alone).
- phi, transmural: phi = 0 on ENDO, phi = 1 on EPI.

Vertex gradients are recovered as the volume-weighted mean of the constant
gradients of the cells around the vertex. At each vertex (Bayer's ``axis``)::

    e1 = grad psi / |grad psi|                      longitudinal, apex -> base
    e2 = grad phi - (grad phi . e1) e1, normalised  transmural, endo -> epi
    e0 = e1 x e2                                    circumferential

and the frame is rotated as in Bayer's ``orient``, Q' = Q R_z(alpha) R_x(beta)::

    f = cos(alpha) e0 + sin(alpha) e1
    a = -sin(alpha) e0 + cos(alpha) e1              cross-fiber, in the wall
    s = cos(beta) a - sin(beta) e2
    n = sin(beta) a + cos(beta) e2                  (n = f x s)

so alpha is the helix angle of f measured from e0 towards e1 in the wall
tangent plane, and beta the rotation of (s, n) about f, measured from the
in-wall cross-fiber direction a (beta = 0: s in the wall, n transmural).
Sign: with z the long axis pointing to the base, e0 = e1 x e2 runs
counter-clockwise seen from the base; alpha > 0 (endocardium, default +50)
makes the fibers rise towards the base while turning counter-clockwise, a
right-handed helix; alpha < 0 (epicardium, -40) a left-handed one.

Transmural profile: alpha(phi) = (1 - phi) alpha_endo + phi alpha_epi and the
same for beta (linear in the angles), as in Bayer's alpha_w(d), beta_w(d).
Bayer's bislerp instead interpolates the two rotated frames Q_endo, Q_epi
along the SO(3) geodesic (quaternion slerp) after replacing Q_endo by the
closest of its four sign-flip symmetries ((f, s, n) -> (f, -s, -n),
(-f, s, -n), (-f, -s, n)). In the LV-only case both frames are rotations of
the same axis frame (e0, e1, e2), and the two profiles differ:

- plain slerp (no flip) agrees with the linear profile at phi = 0, 1/2, 1 and
  differs by at most 2.5 degrees in between for the default angles (beta != 0;
  for beta = 0 it is exactly linear);
- but the symmetry choice picks a flipped frame whenever that is a shorter
  rotation: for the default angles the symmetric endo frames are 120, 120,
  152 and 96.7 degrees from Q_epi, bislerp takes the last one (f -> -f) and
  the fiber axis then turns through the longitudinal direction, helix angle
  (mod 180) 50 -> 95 -> 140 at phi = 0, 1/2, 1, instead of through the
  circumferential one (50 -> 5 -> -40). The same happens for any
  ``|alpha_endo - alpha_epi| > 90`` degrees at beta = 0. The linear profile is
  used so that the helix runs from alpha_endo through 0 to alpha_epi as the
  Model A inputs intend.

Degenerate frames: where grad psi and grad phi are (nearly) parallel -
around the apex, on the long axis - the fallback is ``e2 = grad phi / |grad phi|``,
e1 = the long axis (base-plane normal) projected orthogonally to e2, and on
the axis itself (where that projection vanishes too) the x axis (the y axis
where e2 is within 26 degrees of x), projected. No frame is NaN.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp

from lvuq.errors import InputError, MeshError
from lvuq.fem.mesh import Mesh, facet_plane, orient_facets
from lvuq.fem.scalar import p1_gradients, p1_stiffness
from lvuq.fibers.fields import DEFAULT_ANGLES, FiberField

__all__ = ["DEFAULT_ANGLES", "ldrb", "with_angles", "laplace_dirichlet", "vertex_gradients", "frames_from",
           "DEGENERATE_SIN"]

log = logging.getLogger(__name__)

#: A frame is degenerate where ``|grad phi x e1| < DEGENERATE_SIN |grad phi|``
#: (grad phi and grad psi within about 3 degrees of parallel).
DEGENERATE_SIN = 0.05

#: Above this many unknowns the Laplace problems use AMG-preconditioned CG.
DIRECT_LIMIT = 60_000


def laplace_dirichlet(stiffness: sp.csr_matrix, fixed: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Solve ``K u = 0`` on the free vertices with ``u[fixed] = values`` (elimination).

    Direct sparse solve up to :data:`DIRECT_LIMIT` free unknowns, pyamg-
    preconditioned CG (relative residual 1e-12) above.
    """
    n = stiffness.shape[0]
    u = np.zeros(n)
    u[fixed] = values
    free = np.setdiff1d(np.arange(n), fixed)
    kff = stiffness[free][:, free].tocsr()
    rhs = -(stiffness[free][:, fixed] @ u[fixed])
    if free.size <= DIRECT_LIMIT:
        from scipy.sparse.linalg import spsolve

        u[free] = spsolve(kff.tocsc(), rhs)
    else:
        import pyamg
        from scipy.sparse.linalg import cg

        ml = pyamg.smoothed_aggregation_solver(kff)
        sol, info = cg(kff, rhs, rtol=1e-12, maxiter=2000, M=ml.aspreconditioner())
        if info != 0:
            raise RuntimeError(f"LDRB Laplace solve: CG did not converge (info={info})")
        u[free] = sol
    return u


def vertex_gradients(points: np.ndarray, cells: np.ndarray, u: np.ndarray,
                     gradients: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Volume-weighted mean of the P1 cell gradients around each vertex, shape (n, 3).

    ``gradients``: the ``(grads, volumes)`` of :func:`~lvuq.fem.scalar.p1_gradients`, if at hand.
    """
    grads, vol = gradients if gradients is not None else p1_gradients(points, cells)
    g = np.einsum("ci,cid->cd", u[cells], grads) * np.abs(vol)[:, None]
    n = points.shape[0]
    out = np.zeros((n, 3))
    weight = np.bincount(cells.ravel(), weights=np.repeat(np.abs(vol), 4), minlength=n)
    for d in range(3):
        out[:, d] = np.bincount(cells.ravel(), weights=np.repeat(g[:, d], 4), minlength=n)
    return out / weight[:, None]


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.linalg.norm(v, axis=1)
    return v / np.where(norm > 0, norm, 1.0)[:, None], norm


def _frames(gpsi: np.ndarray, gphi: np.ndarray, axis: np.ndarray):
    """(e0, e1, e2) per vertex with the apex fallback; see the module docstring."""
    e1, npsi = _unit(gpsi)
    e2, n2 = _unit(gphi - np.einsum("ij,ij->i", gphi, e1)[:, None] * e1)
    nphi = np.linalg.norm(gphi, axis=1)
    bad = ~(n2 > DEGENERATE_SIN * nphi) | ~(npsi > 0) | ~(nphi > 0)
    if np.any(bad):
        t, _ = _unit(gphi[bad])
        zero = ~(np.linalg.norm(t, axis=1) > 0)
        t[zero] = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])  # no phi info
        t, _ = _unit(t)
        lon, nl = _unit(axis[None] - (t @ axis)[:, None] * t)
        on_axis = ~(nl > 0.1)
        if np.any(on_axis):  # x, or y where t is close to x: robust to round-off
            ref = np.where(np.abs(t[on_axis, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
            lon[on_axis], _ = _unit(ref - np.einsum("ij,ij->i", ref, t[on_axis])[:, None] * t[on_axis])
        e1[bad], e2[bad] = lon, t
        log.debug("LDRB: %d degenerate frames (apex) replaced", int(bad.sum()))
    e0 = np.cross(e1, e2)
    return e0, e1, e2


def frames_from(points: np.ndarray, cells: np.ndarray, phi: np.ndarray, psi: np.ndarray, axis: np.ndarray,
                gradients: tuple[np.ndarray, np.ndarray] | None = None):
    """The LDRB axes (e0, e1, e2), (n, 3) each, from the Laplace solutions phi, psi and the long ``axis``."""
    gradients = gradients if gradients is not None else p1_gradients(points, cells)
    return _frames(vertex_gradients(points, cells, psi, gradients), vertex_gradients(points, cells, phi, gradients),
                   axis)




def ldrb(mesh: Mesh, alpha_endo: float = DEFAULT_ANGLES["alpha_endo"],
         alpha_epi: float = DEFAULT_ANGLES["alpha_epi"], beta_endo: float = DEFAULT_ANGLES["beta_endo"],
         beta_epi: float = DEFAULT_ANGLES["beta_epi"]) -> FiberField:
    """LDRB fiber field of an LV mesh (facets BASE, ENDO, EPI; vertices ENDOPT, EPIPT).

    Parameters
    ----------
    mesh
        The LV mesh (cm).
    alpha_endo, alpha_epi, beta_endo, beta_epi
        Helix and sheet angles at the endo- and epicardium, degrees, signed
        (see the module docstring for the convention and the profile).

    Returns
    -------
    FiberField with f, s, n, transmural (e2), longitudinal (e1),
    circumferential (e0), phi and psi at the vertices.
    """
    pts, cells = mesh.points, mesh.cells
    endo_v = np.unique(mesh.facet_group("ENDO"))
    epi_v = np.unique(mesh.facet_group("EPI"))
    base_v = np.unique(mesh.facet_group("BASE"))
    if np.intersect1d(endo_v, epi_v).size:
        raise MeshError(f"{mesh.source}: ENDO and EPI share vertices; the transmural problem needs them apart")
    apex = np.union1d(mesh.vertex_group("ENDOPT"), mesh.vertex_group("EPIPT"))
    stiff = p1_stiffness(pts, cells)
    phi = laplace_dirichlet(stiff, np.concatenate([endo_v, epi_v]),
                            np.concatenate([np.zeros(endo_v.size), np.ones(epi_v.size)]))
    base_only = np.setdiff1d(base_v, apex)
    psi = laplace_dirichlet(stiff, np.concatenate([apex, base_only]),
                            np.concatenate([np.zeros(apex.size), np.ones(base_only.size)]))
    base = orient_facets({"BASE": mesh.facet_group("BASE")}, cells, mesh.n_vertices, mesh.source)["BASE"]
    _, axis = facet_plane(pts, base)  # outward base normal: the long axis towards the base
    e0, e1, e2 = frames_from(pts, cells, phi, psi, axis)

    axes = FiberField(f=e0, s=e1, n=e2, transmural=e2, longitudinal=e1, circumferential=e0, phi=phi, psi=psi)
    return with_angles(axes, alpha_endo, alpha_epi, beta_endo, beta_epi)


def with_angles(field: FiberField, alpha_endo: float = DEFAULT_ANGLES["alpha_endo"],
                alpha_epi: float = DEFAULT_ANGLES["alpha_epi"], beta_endo: float = DEFAULT_ANGLES["beta_endo"],
                beta_epi: float = DEFAULT_ANGLES["beta_epi"]) -> FiberField:
    """The LDRB field for other angles on the axes of an LDRB ``field`` (no Laplace solves).

    ``ldrb(mesh, *angles)`` equals ``with_angles(ldrb(mesh), *angles)``; use it
    when only the angles change between samples (Model A).
    """
    if field.transmural is None or field.circumferential is None or field.longitudinal is None or field.phi is None:
        raise InputError("with_angles: the field has no LDRB axes (circumferential, longitudinal, transmural, phi)")
    e0, e1, e2 = field.circumferential, field.longitudinal, field.transmural
    t = np.clip(field.phi, 0.0, 1.0)[:, None]
    alpha = np.radians((1.0 - t) * alpha_endo + t * alpha_epi)
    beta = np.radians((1.0 - t) * beta_endo + t * beta_epi)
    f = np.cos(alpha) * e0 + np.sin(alpha) * e1
    a = -np.sin(alpha) * e0 + np.cos(alpha) * e1
    s = np.cos(beta) * a - np.sin(beta) * e2
    n = np.sin(beta) * a + np.cos(beta) * e2
    return FiberField(f=f, s=s, n=n, transmural=e2, longitudinal=e1, circumferential=e0,
                      phi=field.phi, psi=field.psi)

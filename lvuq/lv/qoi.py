"""The four LV quantities of interest, from vertex positions.

:class:`LVGeometry` holds the index sets a mesh provides (ENDO triangles
oriented into the cavity, base triangles, base rings, apex points, cells);
:func:`lv_qois` evaluates the QoIs for any vertex positions: the reference
configuration (``mesh.points``) or a loaded one (``points + u`` at the
vertices). The base plane and the long axis are taken from the positions
given, so the QoIs do not change under a rigid motion; in the LV problem the
base plane stays fixed (the long-axis displacement of the base is clamped).

- cavity_volume (cm^3): V = -1/3 int_ENDO (x - x0) . n da, n the outward
  wall normal (pointing into the cavity), x0 the point where the long axis
  meets the base plane. Exact for the polyhedral surface: the sum of the
  signed volumes of the tetrahedra (x0, triangle).
- apex_lengthening (cm): distance of EPIPT from the base plane minus that of
  ENDOPT.
- wall_thickness (cm): mean distance of the EPIRING vertices from the long
  axis minus that of the ENDORING vertices.
- wall_volume (cm^3): int_D J dX, the sum of the deformed P1 cell volumes.

Base plane: area-weighted mean normal of the BASE triangles through their
area-weighted centroid, oriented away from the apex. Long axis: the line
through the centroid of the ENDORING vertices (projected onto the base
plane), perpendicular to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from lvuq.errors import InputError, MeshError
from lvuq.fem.mesh import Mesh, boundary_faces, facet_plane, orient_facets

__all__ = ["QOI_NAMES", "LVGeometry", "lv_qois"]

#: QoI names in their column order.
QOI_NAMES = ("cavity_volume", "apex_lengthening", "wall_thickness", "wall_volume")


@dataclass(frozen=True, eq=False)
class LVGeometry:
    """Index sets of an LV mesh needed by :func:`lv_qois`.

    Attributes
    ----------
    cells : (m, 4) int, the tetrahedra
    endo : (k, 3) int, ENDO triangles with the normal pointing into the cavity
    base : (b, 3) int, BASE triangles with the normal pointing away from the apex
    endo_ring, epi_ring : int arrays, base ring vertices
    endo_apex, epi_apex : int, apex vertices
    n_vertices : int, number of mesh vertices (the positions' first dimension)
    """

    cells: np.ndarray
    endo: np.ndarray
    base: np.ndarray
    endo_ring: np.ndarray
    epi_ring: np.ndarray
    endo_apex: int
    epi_apex: int
    n_vertices: int

    @cached_property
    def surface(self) -> np.ndarray:
        """The wall's boundary triangles (k, 3), outward by the right-hand rule: the wall volume is their
        divergence-theorem sum, equal to the sum of the cells' signed volumes for any positions (the
        interior faces cancel), a third as many triangles as lv-medium has cells."""
        return boundary_faces(self.cells, self.n_vertices)[0]

    @classmethod
    def from_mesh(cls, mesh: Mesh) -> LVGeometry:
        """Take the LV groups of ``mesh`` (BASE, ENDO, ENDORING, EPIRING, ENDOPT, EPIPT).

        The facet orientation is recomputed from the cells, so any mesh with
        these groups works (user meshes too).
        """
        def single(name):
            v = mesh.vertex_group(name)
            if len(v) != 1:
                raise MeshError(f"{mesh.source}: vertex group {name!r} has {len(v)} vertices; 1 expected")
            return int(v[0])

        endo_apex, epi_apex = single("ENDOPT"), single("EPIPT")
        # outward (wall) orientation from the cells, whatever the mesh said
        oriented = orient_facets({k: mesh.facet_group(k) for k in ("ENDO", "BASE")},
                                 mesh.cells, mesh.n_vertices, mesh.source)
        x0, normal = facet_plane(mesh.points, oriented["BASE"])
        if (mesh.points[endo_apex] - x0) @ normal > 0:  # the wall's outward base normal points away from the apex
            raise MeshError(f"{mesh.source}: the BASE facets' outward normal points towards the apex")
        return cls(cells=mesh.cells, endo=oriented["ENDO"], base=oriented["BASE"],
                   endo_ring=mesh.vertex_group("ENDORING"), epi_ring=mesh.vertex_group("EPIRING"),
                   endo_apex=endo_apex, epi_apex=epi_apex, n_vertices=mesh.n_vertices)

    def axis(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x0, e): the base-plane point on the long axis and the unit axis (towards the base)."""
        c, e = facet_plane(positions, self.base)
        ring = positions[self.endo_ring].mean(axis=0)
        return ring - ((ring - c) @ e) * e, e


def lv_qois(geometry: LVGeometry, positions: np.ndarray) -> dict[str, float]:
    """The four QoIs for vertex positions, shape (n_vertices, 3), cm.

    Returns a dict with keys :data:`QOI_NAMES` (cm^3, cm, cm, cm^3).
    """
    x = np.asarray(positions, dtype=float)
    if x.shape != (geometry.n_vertices, 3):
        raise InputError(f"lv_qois: positions have shape {x.shape}, expected ({geometry.n_vertices}, 3)")
    x0, e = geometry.axis(x)
    # cavity: outward cavity normal = -n, so V = sum over triangles of det(p0-x0, p1-x0, p2-x0)/6
    # taken with the reversed (cavity-outward) orientation
    p = x[geometry.endo] - x0
    cavity = -np.einsum("ci,ci->", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0
    depth_endo = -(x[geometry.endo_apex] - x0) @ e
    depth_epi = -(x[geometry.epi_apex] - x0) @ e

    def mean_radius(ring):
        d = x[ring] - x0
        return float(np.linalg.norm(d - np.outer(d @ e, e), axis=1).mean())

    p = x[geometry.surface]
    wall = np.einsum("ci,ci->", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0
    return {
        "cavity_volume": float(cavity),
        "apex_lengthening": float(depth_epi - depth_endo),
        "wall_thickness": mean_radius(geometry.epi_ring) - mean_radius(geometry.endo_ring),
        "wall_volume": float(wall),
    }

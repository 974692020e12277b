"""Tetrahedral meshes with named facet and vertex groups.

The :class:`Mesh` container is what every other layer uses. Reading and
writing (meshio, gmsh physical names) live in this module too.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field

import numpy as np

from lvuq.errors import MeshError

__all__ = ["Mesh"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A linear tetrahedral mesh.

    Attributes
    ----------
    points
        Vertex coordinates, shape (n_vertices, 3), in cm.
    cells
        Tetrahedra as vertex indices, shape (n_cells, 4), positively oriented
        (``det[x1-x0, x2-x0, x3-x0] > 0``).
    facets
        Named facet groups: name -> (k, 3) vertex indices of boundary triangles.
    vertex_groups
        Named vertex groups: name -> (k,) vertex indices.
    source
        Where the mesh came from (a path), used in error messages.
    """

    points: np.ndarray
    cells: np.ndarray
    facets: dict[str, np.ndarray] = field(default_factory=dict)
    vertex_groups: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def n_vertices(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_cells(self) -> int:
        return int(self.cells.shape[0])

    def facet_group(self, name: str) -> np.ndarray:
        """Triangles of the facet group ``name``; a clear error if unknown."""
        if name not in self.facets:
            raise MeshError(_unknown(self.source, "facet group", name, self.facets))
        return self.facets[name]

    def vertex_group(self, name: str) -> np.ndarray:
        """Vertex indices of the vertex group ``name``; a clear error if unknown."""
        if name not in self.vertex_groups:
            raise MeshError(_unknown(self.source, "vertex group", name, self.vertex_groups))
        return self.vertex_groups[name]


def _unknown(source: str, kind: str, name: str, known: dict) -> str:
    names = sorted(known)
    hint = difflib.get_close_matches(name, names, n=1)
    did_you_mean = f" (did you mean {hint[0]!r}?)" if hint else ""
    return f"{source}: unknown {kind} {name!r}{did_you_mean}; known: {', '.join(names) or 'none'}"

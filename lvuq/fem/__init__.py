"""Finite-element core: meshes, P1/P2 elements, quadrature, assembly, boundary terms, probes.

Imports only numpy and scipy.
"""

from lvuq.fem.assembly import Pattern, Space, assemble_vector
from lvuq.fem.boundary import FacetSpace, NodalBasis, facet_cells, plane_normal
from lvuq.fem.elements import Element, element
from lvuq.fem.generate import box, sphere_octant
from lvuq.fem.locate import Located, evaluate, locate
from lvuq.fem.mesh import Mesh
from lvuq.fem.quadrature import QuadratureRule, tet_rule, triangle_rule

__all__ = [
    "Mesh",
    "Element",
    "element",
    "QuadratureRule",
    "tet_rule",
    "triangle_rule",
    "Space",
    "Pattern",
    "assemble_vector",
    "FacetSpace",
    "facet_cells",
    "plane_normal",
    "NodalBasis",
    "box",
    "sphere_octant",
    "Located",
    "locate",
    "evaluate",
]

"""Finite-element core: meshes, P1/P2 elements, quadrature, assembly, boundary terms, probes.

Imports only numpy and scipy. The names below are loaded on first use
(PEP 562), so that importing one small module of the package (say
``lvuq.fem.elements`` for the element names a study file may give) does
not import scipy.sparse and scipy.spatial (0.5 s of CPU for a study's driver).
"""

from __future__ import annotations

from lvuq.lazy import lazy_names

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

#: public name -> the module of this package that defines it
_HOME = {
    "Pattern": "assembly", "Space": "assembly", "assemble_vector": "assembly",
    "FacetSpace": "boundary", "NodalBasis": "boundary", "facet_cells": "boundary", "plane_normal": "boundary",
    "Element": "elements", "element": "elements",
    "box": "generate", "sphere_octant": "generate",
    "Located": "locate", "evaluate": "locate", "locate": "locate",
    "Mesh": "mesh",
    "QuadratureRule": "quadrature", "tet_rule": "quadrature", "triangle_rule": "quadrature",
}


__getattr__, __dir__ = lazy_names(__name__, _HOME, __all__)

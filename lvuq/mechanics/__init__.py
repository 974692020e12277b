"""Hyperelastic mechanics: material laws (Guccione, Holzapfel-Ogden, neo-Hookean), problem (residual, Jacobian), Newton, linear solvers.

Imports only numpy and scipy (pyamg / pymetis lazily, when chosen / installed;
numba on the first assembly with the compiled kernels; MKL's libmkl_rt
through ctypes when a PARDISO solver is chosen or "auto" looks for it).

The names below are loaded on first use (PEP 562): a study's driver that
needs only the law registry does not import the solvers (scipy.sparse).
"""

from __future__ import annotations

from lvuq.lazy import lazy_names

__all__ = [
    "MaterialLaw",
    "Guccione",
    "HolzapfelOgden",
    "NeoHookean",
    "LAWS",
    "DEFAULT_LAW",
    "law_class",
    "make_law",
    "strain_energy",
    "second_piola",
    "first_piola",
    "tangent",
    "MechanicsProblem",
    "Dirichlet",
    "Pressure",
    "Robin",
    "newton",
    "NewtonOptions",
    "StepControl",
    "load_stepping",
    "solve",
    "Solution",
    "NewtonHistory",
    "LinearSolver",
    "DirectLU",
    "ReusedLU",
    "AMGKrylov",
    "make_linear_solver",
    "choose_linear_solver",
]

#: public name -> the module of this package that defines it
_HOME = {
    "Guccione": "guccione",
    "HolzapfelOgden": "holzapfel_ogden",
    "DEFAULT_LAW": "laws",
    "LAWS": "laws",
    "law_class": "laws",
    "make_law": "laws",
    "MaterialLaw": "material",
    "first_piola": "material",
    "second_piola": "material",
    "strain_energy": "material",
    "tangent": "material",
    "NeoHookean": "neo_hookean",
    "AMGKrylov": "linsolve",
    "DirectLU": "linsolve",
    "LinearSolver": "linsolve",
    "ReusedLU": "linsolve",
    "choose_linear_solver": "linsolve",
    "make_linear_solver": "linsolve",
    "StepControl": "loadstep",
    "load_stepping": "loadstep",
    "NewtonHistory": "newton",
    "NewtonOptions": "newton",
    "newton": "newton",
    "Solution": "solution",
    "solve": "solution",
    "Dirichlet": "problem",
    "MechanicsProblem": "problem",
    "Pressure": "problem",
    "Robin": "problem",
}

__getattr__, __dir__ = lazy_names(__name__, _HOME, __all__)

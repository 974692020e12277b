"""Assembly of a :class:`~lvuq.mechanics.problem.MechanicsProblem`'s volume and facet terms through its kernels.

``problem.kernels == "numba"``: the compiled kernels of
:mod:`lvuq.mechanics.kernels` (facets) and of the law's kernel module
(``material.kernel_module``, the volume term) add into the global vector /
CSR data in one pass; ``"numpy"``: the reference kernels of
:mod:`lvuq.mechanics.kernels_numpy` return local arrays which are scattered
with :func:`numpy.bincount`. The Robin spring (a constant matrix) is added
by the problem itself.
"""

from __future__ import annotations

import importlib
import os

import numpy as np

from lvuq.errors import InputError
from lvuq.fem.assembly import Space, assemble_vector
from lvuq.fem.boundary import FacetSpace
from lvuq.mechanics import kernels_numpy as ref

__all__ = ["KERNELS", "choose_kernels", "compiled_law", "facet_data", "robin_entries", "residual_terms",
           "tangent_terms"]

KERNELS = ("auto", "numba", "numpy")


def choose_kernels(kernels: str) -> str:
    """``"numba"`` or ``"numpy"`` for a requested ``"auto"`` / ``"numba"`` / ``"numpy"`` (``LVUQ_KERNELS`` decides ``"auto"``)."""
    if kernels not in KERNELS:
        raise InputError(f"MechanicsProblem: kernels {kernels!r} not known; allowed: {', '.join(KERNELS)}")
    if kernels == "auto":
        kernels = os.environ.get("LVUQ_KERNELS", "auto")
        if kernels not in KERNELS:
            raise InputError(f"LVUQ_KERNELS={kernels!r} not known; allowed: {', '.join(KERNELS)}")
    if kernels in ("auto", "numba"):
        from lvuq.mechanics import kernels as compiled

        if compiled.available():
            return "numba"
        if kernels == "numba":
            raise InputError("MechanicsProblem: kernels='numba' needs numba (pip install numba)")
    return "numpy"


def compiled_law(material):
    """The compiled kernel module of a law (``volume_residual``, ``volume_tangent``)."""
    return importlib.import_module(material.kernel_module)


def robin_entries(space: Space, name: str, fs: FacetSpace, k: float) -> tuple[np.ndarray, np.ndarray]:
    """The spring matrix ``k int phi_a phi_b delta_ij dA`` as (positions in the pattern data, values), cached."""
    key = ("robin", name, fs.triangles.shape, hash(fs.triangles.tobytes()), k)
    if key not in space.cache:
        _, pos = facet_data(space, name, fs.triangles)
        mass = np.einsum("fqa,fqb,fq->fab", fs.values, fs.values, fs.da)  # (nf, nb, nb)
        local = k * np.einsum("fab,ij->faibj", mass, np.eye(3))
        keys, inv = np.unique(pos.ravel(), return_inverse=True)
        space.cache[key] = (keys, np.bincount(inv, weights=local.ravel()))
    return space.cache[key]


def facet_data(space: Space, name: str, triangles: np.ndarray) -> tuple[FacetSpace, np.ndarray]:
    """The facet space of a group and the CSR positions of its local matrices, cached on the space."""
    key = ("facets", name, triangles.shape, hash(np.ascontiguousarray(triangles).tobytes()))
    if key not in space.cache:
        topology = space.topology_cache.get(key)  # the facets' cells, shape functions, pattern positions
        if topology is None:
            fs = FacetSpace(space, triangles)
            topology = space.topology_cache[key] = (fs.topology,
                                                     space.pattern.locate(fs.dofs).reshape(fs.dofs.shape[0], -1))
        else:
            fs = FacetSpace(space, triangles, topology=topology[0])
        space.cache[key] = (fs, topology[1])
    return space.cache[key]


def residual_terms(pb, u: np.ndarray, load_factor: float, magnitude: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Material and pressure residual (n,) and, with ``magnitude``, the assembled absolute contributions (n,)."""
    space, n, mat = pb.space, pb.space.n_dofs, pb.material
    if pb.kernels == "numba":
        from lvuq.mechanics import kernels as nbk

        r, r_abs = np.zeros(n), np.zeros(n if magnitude else 0)
        compiled_law(mat).volume_residual(u, space.cell_dofs, pb.frame, pb.frame_det, pb.local_grads, space.dx,
                                          mat.kernel_params(), r, r_abs)
        for fs, p, follower in pb.pressures:
            nbk.facet_residual(u, fs.dofs, fs.values, fs.grads, fs.normal_da, p * load_factor, follower, r, r_abs)
        return r, (r_abs if magnitude else None)
    local = ref.volume_residual(mat, u, space.cell_dofs, pb.frame, pb.frame_det, pb.local_grads, space.dx)
    r = assemble_vector(space.cell_dofs, local, n)
    r_abs = assemble_vector(space.cell_dofs, np.abs(local), n) if magnitude else None
    for fs, p, follower in pb.pressures:
        loc = ref.facet_residual(fs, u, p * load_factor, follower)
        r += assemble_vector(fs.dofs, loc, n)
        if magnitude:
            r_abs += assemble_vector(fs.dofs, np.abs(loc), n)
    return r, r_abs


def tangent_terms(pb, u: np.ndarray, load_factor: float, inverse: np.ndarray | None = None,
                  size: int | None = None) -> np.ndarray:
    """Material and follower-pressure tangent as CSR data.

    Without ``inverse``: the data of the full ``space.pattern``. With
    ``inverse`` (full position -> position in a block's data, -1 dropped;
    :meth:`~lvuq.fem.assembly.Pattern.free_structure`) and ``size``: the
    block's data directly (numba kernels only).
    """
    space, mat, pattern = pb.space, pb.material, pb.space.pattern
    if pb.kernels == "numba":
        from lvuq.mechanics import kernels as nbk

        positions = pattern.cell_positions(inverse).reshape(space.cell_dofs.shape[0], -1)
        if inverse is None:
            inverse, size = np.arange(pattern.nnz), pattern.nnz
        data = np.zeros(size)
        compiled_law(mat).volume_tangent(u, space.cell_dofs, pb.frame, pb.frame_det, pb.local_grads, space.dx,
                                         mat.kernel_params(), positions, data)
        for (fs, p, follower), pos in zip(pb.pressures, pb._pressure_pos):
            if follower:
                nbk.facet_tangent(u, fs.dofs, fs.values, fs.grads, fs.normal_da, p * load_factor, pos, inverse, data)
        return data
    if inverse is not None:
        raise ValueError("tangent_terms: block layouts need the numba kernels")
    local = ref.volume_tangent(mat, u, space.cell_dofs, pb.frame, pb.frame_det, pb.local_grads, space.dx)
    data = pattern.data(local)
    for (fs, p, follower), pos in zip(pb.pressures, pb._pressure_pos):
        if follower:
            loc = ref.facet_tangent(fs, u, p * load_factor)
            data += np.bincount(pos.ravel(), weights=loc.ravel(), minlength=pattern.nnz)
    return data

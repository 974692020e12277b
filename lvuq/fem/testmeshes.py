"""Unstructured test meshes made with gmsh (a test and benchmark dependency).

- :func:`gmsh_box`: an unstructured (Delaunay) tetrahedral brick
  [0, lx] x [0, ly] x [0, lz] with the facet groups of
  :func:`lvuq.fem.generate.box`: LEFT/RIGHT (x = 0 / lx), FRONT/BACK
  (y = 0 / ly), BOTTOM/TOP (z = 0 / lz).

gmsh is imported only when a mesh is made; it is not needed by the FE core.
"""

from __future__ import annotations

import numpy as np

from lvuq.errors import InputError
from lvuq.fem.mesh import Mesh, checked_mesh, orient_positive

__all__ = ["gmsh_box"]

_FACES = {  # name: (axis, at upper end)
    "LEFT": (0, False), "RIGHT": (0, True),
    "FRONT": (1, False), "BACK": (1, True),
    "BOTTOM": (2, False), "TOP": (2, True),
}


def gmsh_box(size: float, lengths: tuple[float, float, float] = (10.0, 1.0, 1.0), seed: int = 0) -> Mesh:
    """An unstructured tetrahedral brick meshed by gmsh.

    Parameters
    ----------
    size
        Target edge length (cm), uniform. For the Land beam (10 x 1 x 1):
        0.25 gives about 1,100 vertices (the 20k-dof P2 benchmark mesh), 0.5
        about 200 vertices.
    lengths
        Edge lengths (cm).
    seed
        gmsh's random seed (``Mesh.RandomSeed``): the same seed and size give
        the same mesh.

    Examples
    --------
    >>> mesh = gmsh_box(0.5)  # doctest: +SKIP
    >>> sorted(mesh.facets)  # doctest: +SKIP
    ['BACK', 'BOTTOM', 'FRONT', 'LEFT', 'RIGHT', 'TOP']
    """
    if not size > 0 or min(lengths) <= 0:
        raise InputError(f"gmsh_box: size and lengths must be positive, got {size!r}, {lengths!r}")
    import gmsh

    owner = not gmsh.isInitialized()
    if owner:
        gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("lvuq-box")
        gmsh.model.occ.addBox(0.0, 0.0, 0.0, *lengths)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.RandomSeed", float(seed))
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.mesh.generate(3)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        points = coords.reshape(-1, 3)
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(tags.size)
        _, cell_nodes = gmsh.model.mesh.getElementsByType(4)  # 4-node tetrahedra
        cells = index[cell_nodes.astype(np.int64)].reshape(-1, 4)
        facets = {}
        for _, tag in gmsh.model.getEntities(2):
            _, tri_nodes = gmsh.model.mesh.getElementsByType(2, tag)  # 3-node triangles
            tris = index[tri_nodes.astype(np.int64)].reshape(-1, 3)
            centre = points[tris].mean(axis=(0, 1))
            for name, (axis, upper) in _FACES.items():
                if abs(centre[axis] - (lengths[axis] if upper else 0.0)) < 1e-9 * max(lengths):
                    facets[name] = tris
        gmsh.model.remove()
    finally:
        if owner:
            gmsh.finalize()
        # gmsh.initialize() resets SIGPIPE to its default action (terminate); Python ignores it,
        # and a later write to a closed socket (e.g. a Dask comm) must not kill the process
        import signal

        signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    # gmsh numbers some nodes on no tetrahedron (geometry points) only when asked; keep what the cells use
    used = np.unique(cells)
    if used.size != points.shape[0]:
        new = np.full(points.shape[0], -1, dtype=np.int64)
        new[used] = np.arange(used.size)
        points, cells = points[used], new[cells]
        facets = {k: new[v] for k, v in facets.items()}
    cells = orient_positive(points, cells)
    return checked_mesh(points, cells, facets, source=f"<gmsh box {lengths}, size {size}, seed {seed}>")

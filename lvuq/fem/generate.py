"""Structured test meshes with named facet groups.

- :func:`box`: a brick [0, lx] x [0, ly] x [0, lz] split into 6 tetrahedra per
  hexahedron (Kuhn split, conforming), facet groups LEFT/RIGHT (x = 0 / lx),
  FRONT/BACK (y = 0 / ly), BOTTOM/TOP (z = 0 / lz); ``distort`` moves the
  interior vertices randomly.
- :func:`sphere_octant`: the octant x, y, z >= 0 of the thick-walled spherical
  shell a <= |X| <= b, facet groups INNER, OUTER and the symmetry planes
  X0, Y0, Z0 (x = 0, y = 0, z = 0).
"""

from __future__ import annotations

import numpy as np

from lvuq.errors import InputError
from lvuq.fem.mesh import Mesh, boundary_faces, orient_positive

__all__ = ["box", "sphere_octant"]

# Kuhn split of the unit cube into 6 tetrahedra along the main diagonal 0-7;
# corners numbered i + 2 j + 4 k.
_KUHN = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]])


def _groups(points: np.ndarray, faces: np.ndarray, tests: dict) -> dict[str, np.ndarray]:
    out = {}
    for name, test in tests.items():
        on = np.all(test(points[faces.ravel()]).reshape(-1, 3), axis=1)
        out[name] = faces[on]
    return out


def box(
    nx: int,
    ny: int,
    nz: int,
    lengths: tuple[float, float, float] = (1.0, 1.0, 1.0),
    distort: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> Mesh:
    """A structured tetrahedral brick.

    Parameters
    ----------
    nx, ny, nz
        Hexahedra per direction (each split into 6 tetrahedra).
    lengths
        Edge lengths (cm).
    distort
        Interior vertices move by up to ``distort`` times the local spacing in
        each direction (uniform random); 0 keeps the grid. Keep below ~0.3 so
        cells stay positive.
    rng
        Generator or seed for the distortion.
    """
    if min(nx, ny, nz) < 1:
        raise InputError(f"box: divisions must be >= 1, got {(nx, ny, nz)}")
    lx, ly, lz = lengths
    gx, gy, gz = (np.linspace(0.0, length, n + 1) for length, n in zip(lengths, (nx, ny, nz)))
    X, Y, Z = np.meshgrid(gx, gy, gz, indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    idx = np.arange(points.shape[0]).reshape(nx + 1, ny + 1, nz + 1)
    corners = np.stack(
        [idx[i : i + nx, j : j + ny, k : k + nz].ravel() for k in (0, 1) for j in (0, 1) for i in (0, 1)], axis=1
    )
    cells = corners[:, _KUHN].reshape(-1, 4)
    if distort:
        gen = np.random.default_rng(rng)
        h = np.array([lx / nx, ly / ny, lz / nz])
        tol = 1e-12 * max(lengths)
        interior = np.all((points > tol) & (points < np.array(lengths) - tol), axis=1)
        points[interior] += distort * h * gen.uniform(-1.0, 1.0, (int(interior.sum()), 3))
    cells = orient_positive(points, cells)
    tol = 1e-9 * max(lengths)
    faces, _ = boundary_faces(cells, points.shape[0])
    facets = _groups(
        points,
        faces,
        {
            "LEFT": lambda p: np.abs(p[:, 0]) < tol,
            "RIGHT": lambda p: np.abs(p[:, 0] - lx) < tol,
            "FRONT": lambda p: np.abs(p[:, 1]) < tol,
            "BACK": lambda p: np.abs(p[:, 1] - ly) < tol,
            "BOTTOM": lambda p: np.abs(p[:, 2]) < tol,
            "TOP": lambda p: np.abs(p[:, 2] - lz) < tol,
        },
    )
    return Mesh(points, cells.astype(np.int64), facets, {}, source=f"<box {nx}x{ny}x{nz}>")


def sphere_octant(n_angle: int, n_radial: int, inner: float = 1.0, outer: float = 2.0) -> Mesh:
    """Octant of a thick-walled spherical shell.

    The triangle x + y + z = 1 (x, y, z >= 0) is split into ``n_angle**2``
    triangles, projected onto the sphere and extruded radially through
    ``n_radial`` uniform layers; each prism is split into 3 tetrahedra by the
    vertex-index rule (conforming).

    Parameters
    ----------
    n_angle
        Divisions of each edge of the octant's spherical triangle.
    n_radial
        Layers through the wall.
    inner, outer
        Radii a < b (cm).
    """
    if not (0.0 < inner < outer) or n_angle < 1 or n_radial < 1:
        raise InputError(f"sphere_octant: need 0 < inner < outer and n >= 1, got {inner}, {outer}, {n_angle}, {n_radial}")
    n = n_angle
    ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    index = {p: k for k, p in enumerate(ij)}
    bary = np.array([(i / n, j / n, 1.0 - (i + j) / n) for i, j in ij])
    bary[:, 2] = np.clip(bary[:, 2], 0.0, None)
    dirs = bary / np.linalg.norm(bary, axis=1, keepdims=True)
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((index[i, j], index[i + 1, j], index[i, j + 1]))
            if i + j < n - 1:
                tris.append((index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]))
    tris = np.sort(np.array(tris), axis=1)  # vertex-index order a < b < c
    m = len(ij)
    radii = np.linspace(inner, outer, n_radial + 1)
    points = (radii[:, None, None] * dirs[None]).reshape(-1, 3)
    cells = []
    for layer in range(n_radial):
        a, b, c = (tris[:, k] + layer * m for k in range(3))
        at, bt, ct = a + m, b + m, c + m
        cells += [np.column_stack(t) for t in ((a, b, c, at), (b, c, at, bt), (c, at, bt, ct))]
    cells = orient_positive(points, np.vstack(cells))
    faces, _ = boundary_faces(cells, points.shape[0])
    tol = 1e-9 * outer
    r = lambda p: np.linalg.norm(p, axis=1)  # noqa: E731
    facets = _groups(
        points,
        faces,
        {
            "INNER": lambda p: np.abs(r(p) - inner) < tol,
            "OUTER": lambda p: np.abs(r(p) - outer) < tol,
            "X0": lambda p: np.abs(p[:, 0]) < tol,
            "Y0": lambda p: np.abs(p[:, 1]) < tol,
            "Z0": lambda p: np.abs(p[:, 2]) < tol,
        },
    )
    return Mesh(points, cells.astype(np.int64), facets, {}, source=f"<sphere octant {n_angle}x{n_radial}>")

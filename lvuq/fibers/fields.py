"""Fiber fields: the :class:`FiberField` container, constant fields, file I/O.

A fiber field is a continuous P1 vector field: one orthonormal, right-handed
frame (f, s, n) per mesh vertex (fiber, sheet, sheet-normal).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lvuq.errors import InputError
from lvuq.fem.mesh import Mesh, read_meshio

__all__ = ["DEFAULT_ANGLES", "FiberField", "orthonormal_frames", "constant_field", "read_field", "write_field_vtu"]

#: Helix and sheet angles (degrees, Bayer et al.'s signs): the Model A means of the original study, the one
#: home of these numbers (the LV model's inputs, problem files and pictures take them from here).
DEFAULT_ANGLES = {"alpha_endo": 50.0, "alpha_epi": -40.0, "beta_endo": -65.0, "beta_epi": 25.0}

log = logging.getLogger(__name__)

_OPTIONAL_VECTORS = ("transmural", "longitudinal", "circumferential")
_OPTIONAL_SCALARS = ("phi", "psi")


@dataclass(frozen=True, eq=False)
class FiberField:
    """One orthonormal right-handed frame per vertex.

    Attributes
    ----------
    f, s, n : (n_vertices, 3) arrays
        Fiber, sheet and sheet-normal unit vectors, ``n = f x s``.
    transmural, longitudinal, circumferential : (n_vertices, 3) arrays or None
        The LDRB reference frame (e2, e1, e0); the random-field perturbation
        rotates (f, s, n) about ``transmural``. None for fields not built by
        a rule (constant fields, files without these arrays).
    phi, psi : (n_vertices,) arrays or None
        LDRB transmural (0 endo, 1 epi) and apex-to-base (0 apex, 1 base)
        coordinates.
    """

    f: np.ndarray
    s: np.ndarray
    n: np.ndarray
    transmural: np.ndarray | None = None
    longitudinal: np.ndarray | None = None
    circumferential: np.ndarray | None = None
    phi: np.ndarray | None = None
    psi: np.ndarray | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.f.shape[0])


def orthonormal_frames(f: np.ndarray, s: np.ndarray, n: np.ndarray, where: str = "<memory>",
                       tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gram-Schmidt (f, then s, then n) on (k, 3) arrays; errors if dependent or left-handed.

    Raises :class:`InputError` naming ``where``, the vector and the first bad row.
    """
    f, s, n = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (f, s, n))

    def unit(v, name):
        norm = np.linalg.norm(v, axis=1)
        bad = np.flatnonzero(~(norm > tol))  # also catches NaN
        if bad.size:
            raise InputError(f"{where}: {name} is zero, NaN or depends on the previous vectors "
                             f"at {bad.size} rows; first: row {bad[0]}")
        return v / norm[:, None]

    f = unit(f, "f")
    s = unit(s - np.einsum("ij,ij->i", s, f)[:, None] * f, "s (after removing its f part)")
    n = n - np.einsum("ij,ij->i", n, f)[:, None] * f - np.einsum("ij,ij->i", n, s)[:, None] * s
    n = unit(n, "n (after removing its f and s parts)")
    left = np.flatnonzero(np.einsum("ij,ij->i", np.cross(f, s), n) < 0)
    if left.size:
        raise InputError(f"{where}: (f, s, n) is left-handed at {left.size} rows (first: row {left[0]}); "
                         "n must point along f x s")
    return f, s, n


def constant_field(mesh: Mesh, f, s, n) -> FiberField:
    """The same frame at every vertex; the three vectors are orthonormalised.

    >>> from lvuq.fem.mesh import Mesh, read_meshio
    >>> m = Mesh(points=np.zeros((4, 3)), cells=np.array([[0, 1, 2, 3]]))
    >>> constant_field(m, [2, 0, 0], [1, 1, 0], [0, 0, 3]).s[0].tolist()
    [0.0, 1.0, 0.0]
    """
    vecs = []
    for name, v in (("f", f), ("s", s), ("n", n)):
        v = np.asarray(v, dtype=float)
        if v.shape != (3,):
            raise InputError(f"constant fiber field: {name} must have 3 components, got shape {v.shape}")
        vecs.append(v)
    f1, s1, n1 = orthonormal_frames(*vecs, where="constant fiber field")
    k = mesh.n_vertices
    return FiberField(f=np.repeat(f1, k, axis=0), s=np.repeat(s1, k, axis=0), n=np.repeat(n1, k, axis=0))


def read_field(path: str | Path, mesh: Mesh) -> FiberField:
    """Read f, s, n per vertex from ``.npz`` or a point-data file meshio reads (VTU, XDMF).

    Arrays must have shape (mesh.n_vertices, 3); for meshio files the points
    must be the mesh's. Frames are orthonormalised per vertex. Optional
    arrays transmural, longitudinal, circumferential (k, 3) and phi, psi (k,)
    are read when present.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such fiber file")
    if path.suffix == ".npz":
        with np.load(path) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    else:
        m = read_meshio(path, "fiber")
        if m.points.shape[0] != mesh.n_vertices:
            raise InputError(f"{path}: {m.points.shape[0]} points, the mesh {mesh.source} has {mesh.n_vertices}")
        scale = float(np.ptp(mesh.points, axis=0).max()) or 1.0
        dev = float(np.abs(np.asarray(m.points, dtype=float)[:, :3] - mesh.points).max())
        if dev > 1e-6 * scale:
            raise InputError(f"{path}: points differ from those of the mesh {mesh.source} (by up to {dev:.3g} cm)")
        arrays = {k: np.asarray(v) for k, v in m.point_data.items()}
    k = mesh.n_vertices
    vectors = {}
    for key in ("f", "s", "n") + _OPTIONAL_VECTORS + _OPTIONAL_SCALARS:
        if key not in arrays:
            if key in ("f", "s", "n"):
                raise InputError(f"{path}: no array {key!r}; found: {', '.join(sorted(arrays)) or 'none'}")
            continue
        want = (k,) if key in _OPTIONAL_SCALARS else (k, 3)
        a = np.asarray(arrays[key], dtype=float)
        if a.shape != want:
            raise InputError(f"{path}: array {key!r} has shape {a.shape}, expected {want}")
        vectors[key] = a
    f, s, n = orthonormal_frames(vectors.pop("f"), vectors.pop("s"), vectors.pop("n"), where=str(path))
    log.info("read fiber field %s (%d vertices)", path, k)
    return FiberField(f=f, s=s, n=n, **vectors)


def write_field_vtu(mesh: Mesh, field: FiberField, path: str | Path) -> None:
    """Write the mesh with point data f, s, n (and the LDRB arrays when set) as VTU."""
    import meshio

    point_data = {"f": field.f, "s": field.s, "n": field.n}
    for key in _OPTIONAL_VECTORS + _OPTIONAL_SCALARS:
        value = getattr(field, key)
        if value is not None:
            point_data[key] = value
    meshio.write(Path(path), meshio.Mesh(mesh.points, [("tetra", mesh.cells)], point_data=point_data))

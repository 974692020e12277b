"""Tetrahedral meshes with named facet and vertex groups, and their I/O.

The :class:`Mesh` container is what every other layer uses. :func:`read_mesh`
reads any tetrahedral mesh meshio reads (named groups from gmsh physical
names, meshio cell sets and point sets), checks it (no tetrahedra, degenerate
or inverted cells, facets that are not boundary faces are errors) and derives
the LV groups ENDORING, EPIRING, ENDOPT, EPIPT, MYOCARDIUM when the file
does not name them (:mod:`lvuq.fem.groups`). :func:`write_mesh` writes gmsh 2.2 (with physical names; round-trips
through :func:`read_mesh`) or VTU (for viewing).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lvuq.errors import MeshError, did_you_mean
from lvuq.fem.groups import derive_lv_groups, facet_plane

__all__ = [
    "orient_positive",
    "Mesh",
    "read_mesh",
    "read_meshio",
    "write_mesh",
    "check_cells",
    "checked_mesh",
    "orient_facets",
    "signed_volumes",
    "boundary_faces",
    "facet_plane",
    "derive_lv_groups",
    "DEGENERATE_RTOL",
]

log = logging.getLogger(__name__)

#: A cell whose ``|volume|`` is below this fraction of the mean ``|volume|`` is degenerate.
DEGENERATE_RTOL = 1e-8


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
        Named facet groups: name -> (k, 3) vertex indices of boundary triangles
        (:func:`read_mesh` orients them with the normal pointing out of the
        domain, right-hand rule).
    vertex_groups
        Named vertex groups: name -> (k,) vertex indices.
    source
        Where the mesh came from (a path), used in error messages.
    cell_groups
        Named cell groups: name -> (k,) cell indices (gmsh volume physical groups).
    tags
        gmsh physical tags of the groups read from the file: (dim, tag) -> name.
    derived
        Names of the groups that were derived, not read (:mod:`lvuq.fem.groups`).
    """

    points: np.ndarray
    cells: np.ndarray
    facets: dict[str, np.ndarray] = field(default_factory=dict)
    vertex_groups: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = "<memory>"
    cell_groups: dict[str, np.ndarray] = field(default_factory=dict)
    tags: dict[tuple[int, int], str] = field(default_factory=dict)
    derived: tuple[str, ...] = ()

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
    return f"{source}: unknown {kind} {name!r}; {did_you_mean(name, names, f'{kind}s in the mesh')}"


# ------------------------------------------------------------------ checks
# Faces of a positively oriented tet (a0, a1, a2, a3), each with its normal
# pointing out of the cell: the face opposite vertex i is row i.
_OUTWARD_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def signed_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Signed tetrahedron volumes ``det[x1-x0, x2-x0, x3-x0] / 6``, shape (m,), cm^3."""
    x = points[cells]
    d = x[:, 1:] - x[:, :1]
    return np.einsum("ci,ci->c", d[:, 0], np.cross(d[:, 1], d[:, 2])) / 6.0


def orient_positive(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """A copy of ``cells`` (m, 4) with every negatively oriented tetrahedron's last two nodes swapped."""
    cells = cells.copy()
    neg = signed_volumes(points, cells) < 0
    cells[neg, 2], cells[neg, 3] = cells[neg, 3].copy(), cells[neg, 2].copy()
    return cells


def check_cells(points: np.ndarray, cells: np.ndarray, source: str = "<memory>") -> np.ndarray:
    """Raise :class:`MeshError` for degenerate or inverted tetrahedra.

    A cell is degenerate when ``|V| <= DEGENERATE_RTOL * mean |V|`` and
    inverted when ``V < 0``. Returns the signed volumes, shape (m,), cm^3.
    """
    vol = signed_volumes(points, cells)
    scale = float(np.mean(np.abs(vol))) if vol.size else 0.0
    bad = np.flatnonzero(np.abs(vol) <= DEGENERATE_RTOL * scale)
    if bad.size:
        raise MeshError(
            f"{source}: {bad.size} degenerate cells (|volume| <= {DEGENERATE_RTOL:g} x mean "
            f"{scale:.3g} cm^3); first: cell {bad[0]} with vertices {cells[bad[0]].tolist()}, "
            f"volume {vol[bad[0]]:.3g}")
    bad = np.flatnonzero(vol < 0)
    if bad.size:
        raise MeshError(
            f"{source}: {bad.size} inverted cells (negative orientation "
            f"det[x1-x0, x2-x0, x3-x0] < 0); first: cell {bad[0]} with vertices "
            f"{cells[bad[0]].tolist()}, volume {vol[bad[0]]:.3g}; all cells must be positively oriented")
    return vol


def _face_keys(tris: np.ndarray, n: int) -> np.ndarray:
    s = np.sort(tris, axis=1).astype(np.int64)
    return (s[:, 0] * n + s[:, 1]) * n + s[:, 2]


def boundary_faces(cells: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Boundary triangles of a tet mesh, oriented outward.

    Returns
    -------
    faces : (k, 3) int array, outward normal by the right-hand rule (cells
        positively oriented)
    keys : (k,) sorted int64 keys of the faces' vertex sets (for lookups)
    """
    if n_vertices >= 2**21:
        raise MeshError(f"meshes with {n_vertices} >= 2^21 vertices are not supported")
    faces = cells[:, _OUTWARD_FACES].reshape(-1, 3)
    keys = _face_keys(faces, n_vertices)
    uniq, first, counts = np.unique(keys, return_index=True, return_counts=True)
    once = counts == 1
    return faces[first[once]], uniq[once]


def orient_facets(facets: dict[str, np.ndarray], cells: np.ndarray, n: int,
                  source: str = "<memory>") -> dict[str, np.ndarray]:
    """Check that facets are boundary faces of ``cells``; return them oriented outward.

    Raises :class:`MeshError` naming the group, the count and the first
    triangle that is not a boundary face.
    """
    if not facets:
        return {}
    bfaces, bkeys = boundary_faces(cells, n)
    out = {}
    for name, tris in facets.items():
        keys = _face_keys(tris, n)
        pos = np.clip(np.searchsorted(bkeys, keys), 0, max(len(bkeys) - 1, 0))
        bad = np.flatnonzero(bkeys[pos] != keys) if len(bkeys) else np.arange(len(tris))
        if bad.size:
            raise MeshError(
                f"{source}: facet group {name!r}: {bad.size} of {len(tris)} triangles are not "
                f"boundary faces of the tetrahedra; first: triangle {bad[0]} with vertices "
                f"{tris[bad[0]].tolist()}")
        out[name] = bfaces[pos]
    return out


# --------------------------------------------------------------------- I/O
def read_mesh(path: str | Path) -> Mesh:
    """Read a tetrahedral mesh with named groups (any format meshio reads).

    Facet groups come from triangle cells tagged with gmsh physical groups
    (``field_data`` names; unnamed tags are named by their number) and from
    meshio cell sets of triangle blocks; vertex groups from "vertex" cells
    with physical names and from meshio point sets; cell groups from tagged
    tetrahedra; curve (dim 1) groups are ignored. Points not used by any
    tetrahedron are dropped (vertices renumbered). Facets are returned
    oriented outward. LV groups are derived by :func:`derive_lv_groups`.

    Raises
    ------
    MeshError
        Missing or unreadable file, no tetrahedra, degenerate or inverted
        cells, facets that are not boundary faces of the tetrahedra.
    """
    path = Path(path)
    source = str(path)
    key = _cache_key(path)
    kept = _from_cache(key, source)
    if kept is not None:
        return kept
    mesh = _read_mesh(path, source)
    _to_cache(key, mesh)
    return mesh


def _read_mesh(path: Path, source: str) -> Mesh:
    m = read_meshio(path, "mesh")

    tets = [b.data[:, :4] for b in m.cells if b.type in ("tetra", "tetra10")]
    if not tets:
        kinds = sorted({b.type for b in m.cells}) or ["none"]
        raise MeshError(f"{source}: 0 tetrahedra (cell types found: {', '.join(kinds)})")
    cells = np.concatenate(tets).astype(np.int64)
    facets, vgroups, cgroups, tags = _named_groups(m)

    points = np.asarray(m.points, dtype=float)
    if points.shape[1] != 3:
        raise MeshError(f"{source}: points have {points.shape[1]} coordinates, 3 needed")
    used = np.unique(cells)
    if used.size < points.shape[0]:  # compact: drop points not in any tet
        new = np.full(points.shape[0], -1, dtype=np.int64)
        new[used] = np.arange(used.size)
        for name, tris in facets.items():
            if np.any(new[tris] < 0):
                raise MeshError(f"{source}: facet group {name!r} uses points that are in no tetrahedron")
            facets[name] = new[tris]
        for name, v in vgroups.items():
            vgroups[name] = new[v][new[v] >= 0]
        points, cells = points[used], new[cells]

    mesh = checked_mesh(points, cells, facets, vgroups, source, derive=False)
    return derive_lv_groups(replace(mesh, cell_groups=cgroups, tags=tags))


@functools.cache
def _reader_hash() -> str:
    """Hash of the code that reads meshes (this module, the LV groups'), computed once per process."""
    import hashlib

    from lvuq.fem import groups

    h = hashlib.sha256()
    for module in (__file__, groups.__file__):
        h.update(Path(module).read_bytes())
    return h.hexdigest()[:16]


def _cache_key(path: Path) -> str | None:
    """The cache key of a mesh file: its content and the code that reads it."""
    from lvuq.cachedir import file_sha256

    if not path.is_file():
        return None  # read_meshio says so
    try:
        return f"{file_sha256(path)[:32]}-{_reader_hash()}"
    except OSError:
        return None


def _to_cache(key: str | None, mesh: Mesh) -> None:
    """Keep what :func:`read_mesh` made of a file (cache ``meshes``: 5-20x faster than parsing it again)."""
    import json

    from lvuq.cachedir import save_arrays

    if key is None:
        return
    arrays = {"points": mesh.points, "cells": mesh.cells}
    names = {}
    for kind, groups in (("facets", mesh.facets), ("vertex_groups", mesh.vertex_groups),
                         ("cell_groups", mesh.cell_groups)):
        names[kind] = list(groups)
        arrays.update({f"{kind}{k}": v for k, v in enumerate(groups.values())})
    meta = {"names": names, "tags": [[d, t, n] for (d, t), n in mesh.tags.items()], "derived": list(mesh.derived)}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    save_arrays("meshes", key, arrays)


def _from_cache(key: str | None, source: str) -> Mesh | None:
    import json

    from lvuq.cachedir import load_arrays

    a = load_arrays("meshes", key) if key is not None else None
    if a is None:
        return None
    try:
        meta = json.loads(a["meta"].tobytes().decode())
        groups = {kind: {n: a[f"{kind}{k}"] for k, n in enumerate(names)} for kind, names in meta["names"].items()}
        return Mesh(points=a["points"], cells=a["cells"], facets=groups["facets"],
                    vertex_groups=groups["vertex_groups"], source=source, cell_groups=groups["cell_groups"],
                    tags={(int(d), int(t)): n for d, t, n in meta["tags"]}, derived=tuple(meta["derived"]))
    except (KeyError, ValueError, TypeError):
        return None  # a damaged entry: parsed again, and replaced


def checked_mesh(points: np.ndarray, cells: np.ndarray, facets: dict[str, np.ndarray] | None = None,
                 vertex_groups: dict[str, np.ndarray] | None = None, source: str = "<memory>",
                 derive: bool = True) -> Mesh:
    """A :class:`Mesh` from arrays, checked as :func:`read_mesh` checks a file.

    Raises :class:`MeshError` for degenerate or inverted cells and for facets
    that are not boundary faces; orients the facets outward and derives the
    LV groups (:func:`derive_lv_groups`) unless ``derive`` is false.
    """
    points = np.asarray(points, dtype=float)
    cells = np.asarray(cells, dtype=np.int64)
    if cells.size == 0:
        raise MeshError(f"{source}: 0 tetrahedra")
    check_cells(points, cells, source)
    facets = orient_facets({k: np.asarray(v, dtype=np.int64) for k, v in (facets or {}).items()},
                            cells, points.shape[0], source)
    vgroups = {k: np.asarray(v, dtype=np.int64) for k, v in (vertex_groups or {}).items()}
    mesh = Mesh(points=points, cells=cells, facets=facets, vertex_groups=vgroups, source=source)
    return derive_lv_groups(mesh) if derive else mesh


def read_meshio(path: str | Path, what: str = "mesh"):
    """``meshio.read`` with one-line :class:`MeshError` messages and a quiet stdout.

    meshio prints the errors of the formats it tries on stdout (``.msh`` is
    tried as ANSYS first) and exits when none works; here ``.msh`` is read as
    gmsh, and what meshio prints goes into the error message instead.
    """
    import contextlib
    import io

    import meshio  # lazily: meshio is slow to import

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such {what} file")
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            return meshio.read(path, file_format="gmsh" if path.suffix == ".msh" else None)
    except (Exception, SystemExit) as exc:  # meshio raises many types, and exits on unreadable files
        said = "" if isinstance(exc, SystemExit) else str(exc)
        msg = " ".join(f"{printed.getvalue()} {said}".replace("Error:", "").split()) or type(exc).__name__
        raise MeshError(f"{path}: cannot read {what}: {msg}") from exc


def _named_groups(m) -> tuple[dict, dict, dict, dict]:
    """Facet, vertex and cell groups of a meshio mesh and the physical tags: (dim, tag) -> name."""
    names = {}  # (dim, tag) -> name
    for name, value in (m.field_data or {}).items():
        value = np.atleast_1d(value)
        if value.size >= 2:
            names[(int(value[1]), int(value[0]))] = name
    parts: dict[int, dict[str, list]] = {0: {}, 2: {}, 3: {}}
    tags = {}
    phys = m.cell_data.get("gmsh:physical")
    n_tets = 0
    for i, block in enumerate(m.cells):
        dim = {"triangle": 2, "triangle6": 2, "vertex": 0, "tetra": 3, "tetra10": 3}.get(block.type)
        if dim is None:
            continue
        if dim == 3:
            n_tets += len(block.data)
        if phys is None:
            continue
        block_tags = np.asarray(phys[i]).astype(np.int64)
        # facets: corner vertices; cells: indices among all tetrahedra
        data = (block.data[:, :3] if dim == 2 else
                np.arange(n_tets - len(block.data), n_tets) if dim == 3 else block.data)
        for tag in np.unique(block_tags):
            name = names.get((dim, int(tag)), str(int(tag)))
            tags[(dim, int(tag))] = name
            parts[dim].setdefault(name, []).append(data[block_tags == tag])
    facet_parts, vertex_parts = parts[2], parts[0]
    for name, per_block in (m.cell_sets or {}).items():
        if name.startswith("gmsh:") or name in facet_parts or name in vertex_parts or name in parts[3]:
            continue
        offset = 0
        for block, idx in zip(m.cells, per_block):
            if idx is not None and len(idx) and block.type == "triangle":
                facet_parts.setdefault(name, []).append(block.data[np.asarray(idx)])
            elif idx is not None and len(idx) and block.type in ("tetra", "tetra10"):
                parts[3].setdefault(name, []).append(offset + np.asarray(idx))
            offset += len(block.data) if block.type in ("tetra", "tetra10") else 0
    for name, idx in (m.point_sets or {}).items():
        if name not in vertex_parts:
            vertex_parts[name] = [np.asarray(idx)]
    facets = {k: np.concatenate(v).astype(np.int64).reshape(-1, 3) for k, v in facet_parts.items()}
    vgroups = {k: np.unique(np.concatenate(v).astype(np.int64).ravel()) for k, v in vertex_parts.items()}
    cgroups = {k: np.unique(np.concatenate(v).astype(np.int64)) for k, v in parts[3].items()}
    return facets, vgroups, cgroups, tags


def write_mesh(mesh: Mesh, path: str | Path) -> None:
    """Write a mesh as gmsh 2.2 ASCII (``.msh``) or VTU (``.vtu``).

    ``.msh`` keeps every group as a gmsh physical group with its name
    (facets: triangles, dim 2; vertex groups: points, dim 0; the cells: the
    volume "DOMAIN"), so :func:`read_mesh` returns the same points, cells and
    groups. ``.vtu`` is for viewing: cell data ``facet_group`` (0 on tets,
    i + 1 on the triangles of the i-th facet group, sorted by name) and one
    0/1 point-data array per vertex group.
    """
    import meshio

    path = Path(path)
    fnames, vnames = sorted(mesh.facets), sorted(mesh.vertex_groups)
    if path.suffix == ".msh":
        groups = [("triangle", name, mesh.facets[name], 2) for name in fnames]
        groups += [("vertex", name, np.reshape(mesh.vertex_groups[name], (-1, 1)), 0) for name in vnames]
        vol_name = "DOMAIN"
        while vol_name in mesh.facets or vol_name in mesh.vertex_groups:
            vol_name += "_"
        groups.append(("tetra", vol_name, mesh.cells, 3))
        cells, phys, field_data = [], [], {}
        for tag, (kind, name, data, dim) in enumerate(groups, start=1):
            cells.append((kind, np.asarray(data)))
            phys.append(np.full(len(data), tag, dtype=np.int32))
            field_data[name] = np.array([tag, dim])
        out = meshio.Mesh(mesh.points, cells, field_data=field_data,
                          cell_data={"gmsh:physical": phys, "gmsh:geometrical": phys})
        meshio.write(path, out, file_format="gmsh22", binary=False)
    elif path.suffix == ".vtu":
        cells = [("tetra", mesh.cells)] + [("triangle", mesh.facets[k]) for k in fnames]
        group = [np.zeros(mesh.n_cells, dtype=np.int32)] + [
            np.full(len(mesh.facets[k]), i + 1, dtype=np.int32) for i, k in enumerate(fnames)]
        point_data = {}
        for k in vnames:
            mask = np.zeros(mesh.n_vertices, dtype=np.int32)
            mask[mesh.vertex_groups[k]] = 1
            point_data[k] = mask
        meshio.write(path, meshio.Mesh(mesh.points, cells, point_data=point_data,
                                       cell_data={"facet_group": group}))
    else:
        raise MeshError(f"{path}: unknown mesh file suffix {path.suffix!r}; allowed: .msh, .vtu")
    log.info("wrote %s (%d vertices, %d cells)", path, mesh.n_vertices, mesh.n_cells)

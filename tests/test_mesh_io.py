"""Mesh I/O: gmsh round trip, named groups, LV group derivation, clear errors."""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from lvuq.errors import MeshError
from lvuq.fem.mesh import Mesh, boundary_faces, checked_mesh, read_mesh, signed_volumes, write_mesh
from lvuq.lv.geometry import lv_mesh

# unit cube split into 6 positively oriented tets (Kuhn triangulation)
CUBE = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)
KUHN = np.array([[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]])


def _cube_cells():
    cells = KUHN.copy()
    neg = signed_volumes(CUBE, cells) < 0
    cells[neg] = cells[neg][:, [0, 2, 1, 3]]
    return cells


def _write_msh(path, points, cells, triangles=None, names=True):
    """A gmsh 2.2 file written by meshio directly (independent of write_mesh)."""
    blocks, phys, field = [("tetra", cells)], [np.full(len(cells), 9, dtype=np.int32)], {"VOL": np.array([9, 3])}
    if triangles is not None:
        blocks.append(("triangle", triangles))
        phys.append(np.full(len(triangles), 4, dtype=np.int32))
        if names:
            field["BOTTOM"] = np.array([4, 2])
    m = meshio.Mesh(points, blocks, field_data=field, cell_data={"gmsh:physical": phys, "gmsh:geometrical": phys})
    meshio.write(path, m, file_format="gmsh22", binary=False)
    return path


@pytest.fixture(scope="module")
def coarse():
    return lv_mesh("coarse")


def test_round_trip_keeps_points_cells_groups(coarse, tmp_path):
    path = tmp_path / "lv.msh"
    write_mesh(coarse, path)
    back = read_mesh(path)
    np.testing.assert_array_equal(back.points, coarse.points)
    np.testing.assert_array_equal(back.cells, coarse.cells)
    assert sorted(back.facets) == ["BASE", "ENDO", "EPI"]
    assert sorted(back.vertex_groups) == ["ENDOPT", "ENDORING", "EPIPT", "EPIRING"]
    for k, v in coarse.facets.items():
        np.testing.assert_array_equal(back.facets[k], v)
    for k, v in coarse.vertex_groups.items():
        np.testing.assert_array_equal(back.vertex_groups[k], v)
    assert back.source == str(path)


def test_vtu_is_readable_for_viewing(coarse, tmp_path):
    path = tmp_path / "lv.vtu"
    write_mesh(coarse, path)
    m = meshio.read(path)
    assert m.point_data["ENDOPT"].sum() == 1 and m.point_data["ENDORING"].sum() == len(coarse.vertex_groups["ENDORING"])
    back = read_mesh(path)  # tets and points survive; names are not part of VTU
    np.testing.assert_array_equal(back.cells, coarse.cells)
    np.testing.assert_allclose(back.points, coarse.points)


def test_physical_names_and_outward_facets(tmp_path):
    cells = _cube_cells()
    bottom = np.array([[0, 1, 3], [0, 3, 2]])  # z = 0, normal +z by the right-hand rule: inward
    mesh = read_mesh(_write_msh(tmp_path / "cube.msh", CUBE, cells, bottom))
    tris = mesh.facet_group("BOTTOM")
    x = mesh.points[tris]
    normal = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    np.testing.assert_allclose(normal / np.linalg.norm(normal, axis=1)[:, None], [[0, 0, -1]] * 2)
    np.testing.assert_array_equal(np.sort(tris, axis=1), np.sort(bottom, axis=1))
    # boundary_faces: 12 outward triangles, total outward area-vector zero (closed surface)
    faces, _ = boundary_faces(mesh.cells, mesh.n_vertices)
    assert len(faces) == 12
    f = mesh.points[faces]
    np.testing.assert_allclose(np.cross(f[:, 1] - f[:, 0], f[:, 2] - f[:, 0]).sum(axis=0), 0, atol=1e-14)
    # divergence theorem: 1/3 sum x . n dA over the boundary = volume 1
    vol = np.einsum("ci,ci->", f[:, 0], np.cross(f[:, 1] - f[:, 0], f[:, 2] - f[:, 0])) / 6
    assert vol == pytest.approx(1.0, rel=1e-14)


def test_unnamed_physical_tag_is_named_by_number(tmp_path):
    mesh = read_mesh(_write_msh(tmp_path / "c.msh", CUBE, _cube_cells(), np.array([[0, 1, 3]]), names=False))
    assert "4" in mesh.facets


def test_cell_sets_and_point_sets(tmp_path):
    cells = _cube_cells()
    m = meshio.Mesh(CUBE, [("tetra", cells), ("triangle", np.array([[0, 1, 3], [0, 3, 2]]))],
                    cell_sets={"BOTTOM": [np.array([], dtype=int), np.array([0, 1])]},
                    point_sets={"CORNER": np.array([7])})
    path = tmp_path / "c.inp"  # Abaqus: element and node sets
    meshio.write(path, m)
    mesh = read_mesh(path)
    assert len(mesh.facet_group("BOTTOM")) == 2
    np.testing.assert_array_equal(mesh.vertex_group("CORNER"), [7])
    # element sets of tetrahedra are cell groups
    m = meshio.Mesh(CUBE, [("triangle", np.array([[0, 1, 3]])), ("tetra", cells)],
                    cell_sets={"PART": [np.array([], dtype=int), np.array([1, 2, 5])]})
    meshio.write(tmp_path / "p.inp", m)
    np.testing.assert_array_equal(read_mesh(tmp_path / "p.inp").cell_groups["PART"], [1, 2, 5])


def test_unknown_group_names_list_known(coarse):
    with pytest.raises(MeshError, match=r"unknown facet group 'END0'; did you mean 'ENDO'\? facet groups in the mesh: BASE, ENDO, EPI"):
        coarse.facet_group("END0")
    with pytest.raises(MeshError, match=r"unknown vertex group 'APEX'; .*vertex groups in the mesh: ENDOPT, ENDORING, EPIPT, EPIRING"):
        coarse.vertex_group("APEX")


def test_inverted_cell_is_an_error(tmp_path):
    cells = _cube_cells()
    cells[3] = cells[3][[1, 0, 2, 3]]
    path = _write_msh(tmp_path / "inv.msh", CUBE, cells)
    with pytest.raises(MeshError) as err:
        read_mesh(path)
    msg = str(err.value)
    assert str(path) in msg and "1 inverted cells" in msg and "first: cell 3" in msg and "\n" not in msg


def test_degenerate_cell_is_an_error(tmp_path):
    points = np.vstack([CUBE, [[0.5, 0.5, 0.0]]])  # on the bottom face
    cells = np.vstack([_cube_cells(), [[0, 1, 8, 3]]])  # flat: all four in z = 0
    path = _write_msh(tmp_path / "deg.msh", points, cells)
    with pytest.raises(MeshError, match=r"deg\.msh: 1 degenerate cells.*first: cell 6"):
        read_mesh(path)


def test_no_tetrahedra_missing_and_unreadable_files(tmp_path):
    path = tmp_path / "tri.msh"
    meshio.write(path, meshio.Mesh(CUBE[:4], [("triangle", np.array([[0, 1, 2]]))]), file_format="gmsh22",
                 binary=False)
    with pytest.raises(MeshError, match=r"tri\.msh: 0 tetrahedra \(cell types found: triangle\)"):
        read_mesh(path)
    with pytest.raises(MeshError, match=r"nope\.msh: no such mesh file"):
        read_mesh(tmp_path / "nope.msh")
    bad = tmp_path / "bad.msh"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match=r"bad\.msh: cannot read mesh"):
        read_mesh(bad)


def test_interior_facet_is_an_error(tmp_path):
    cells = _cube_cells()
    interior = cells[0][[0, 2, 3]][None]  # the faces through the diagonal 0-7 are interior
    path = _write_msh(tmp_path / "int.msh", CUBE, cells, interior)
    with pytest.raises(MeshError, match=r"facet group 'BOTTOM': 1 of 1 triangles are not boundary faces"):
        read_mesh(path)


def test_unused_points_are_dropped(tmp_path):
    points = np.vstack([[[5.0, 5.0, 5.0]], CUBE])  # an extra geometry point first
    mesh = read_mesh(_write_msh(tmp_path / "u.msh", points, _cube_cells() + 1, np.array([[1, 2, 4]])))
    np.testing.assert_array_equal(mesh.points, CUBE)
    np.testing.assert_array_equal(np.sort(mesh.facet_group("BOTTOM")[0]), [0, 1, 3])
    assert signed_volumes(mesh.points, mesh.cells).sum() == pytest.approx(1.0)


def test_lv_groups_are_derived_when_not_named(coarse, tmp_path):
    bare = Mesh(points=coarse.points, cells=coarse.cells, facets=coarse.facets)
    path = tmp_path / "bare.msh"
    write_mesh(bare, path)
    back = read_mesh(path)
    for k in ("ENDORING", "EPIRING", "ENDOPT", "EPIPT"):
        np.testing.assert_array_equal(back.vertex_group(k), coarse.vertex_groups[k])


def test_checked_mesh_rejects_inverted_arrays():
    cells = _cube_cells()
    with pytest.raises(MeshError, match="6 inverted cells"):
        checked_mesh(CUBE, cells[:, [1, 0, 2, 3]], source="<cube>")


def test_derived_apex_and_rings_on_a_tilted_user_mesh(coarse, tmp_path):
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_rotvec([0.7, 0.2, -0.4])
    user = Mesh(points=rot.apply(coarse.points) + [1.0, 2.0, 3.0], cells=coarse.cells, facets=coarse.facets)
    path = tmp_path / "tilted.msh"
    write_mesh(user, path)
    back = read_mesh(path)
    for k in ("ENDOPT", "EPIPT", "ENDORING", "EPIRING"):
        np.testing.assert_array_equal(back.vertex_group(k), coarse.vertex_groups[k])


def test_write_mesh_unknown_suffix(coarse, tmp_path):
    with pytest.raises(MeshError, match=r"unknown mesh file suffix '\.stl'; allowed: \.msh, \.vtu"):
        write_mesh(coarse, tmp_path / "lv.stl")


def test_cell_groups_tags_and_ignored_curves(tmp_path):
    cells = _cube_cells()
    blocks = [("tetra", cells[:2]), ("tetra", cells[2:]), ("triangle", np.array([[0, 1, 3]])),
              ("line", np.array([[0, 1]])), ("vertex", np.array([[7]]))]
    tags = [np.full(len(c), t, dtype=np.int32) for (_, c), t in zip(blocks, (9, 5, 4, 3, 2))]
    field = {"VOL": np.array([9, 3]), "BOTTOM": np.array([4, 2]), "EDGE": np.array([3, 1]),
             "CORNER": np.array([2, 0])}
    path = tmp_path / "tagged.msh"
    meshio.write(path, meshio.Mesh(CUBE, blocks, field_data=field,
                                   cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags}),
                 file_format="gmsh22", binary=False)
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.cell_groups["VOL"], [0, 1])
    np.testing.assert_array_equal(mesh.cell_groups["5"], [2, 3, 4, 5])  # unnamed tag: named by its number
    assert mesh.tags == {(3, 9): "VOL", (3, 5): "5", (2, 4): "BOTTOM", (0, 2): "CORNER"}
    assert "EDGE" not in mesh.vertex_groups and "EDGE" not in mesh.facets  # curves are not groups
    assert mesh.derived == ()  # not an LV mesh


def test_derived_groups_are_recorded_and_redone_after_mapping(coarse, tmp_path):
    from lvuq.fem.groups import map_groups

    bare = read_mesh(_bare(coarse, tmp_path))
    assert bare.derived == ("ENDORING", "ENDOPT", "EPIRING", "EPIPT", "MYOCARDIUM")
    np.testing.assert_array_equal(bare.cell_groups["MYOCARDIUM"], np.arange(coarse.n_cells))
    # a mapping reads the mesh's groups as given (a swap is a swap) and derives again from the result
    swapped = map_groups(bare, {"ENDO": "EPI", "EPI": "ENDO"})
    np.testing.assert_array_equal(swapped.facets["ENDO"], bare.facets["EPI"])
    np.testing.assert_array_equal(swapped.facets["EPI"], bare.facets["ENDO"])
    np.testing.assert_array_equal(swapped.vertex_groups["ENDORING"], coarse.vertex_groups["EPIRING"])
    np.testing.assert_array_equal(swapped.vertex_groups["EPIPT"], coarse.vertex_groups["ENDOPT"])
    assert set(swapped.derived) == set(bare.derived)


def test_mesh_in_cm_scales_points_only(coarse):
    from lvuq.fem.units import mesh_in_cm

    assert mesh_in_cm(coarse, "cm") is coarse
    m = mesh_in_cm(coarse, "m")
    np.testing.assert_array_equal(m.points, 100.0 * coarse.points)
    assert m.cells is coarse.cells and m.facets is coarse.facets


def _bare(mesh, tmp_path):
    path = tmp_path / "bare.msh"
    write_mesh(Mesh(points=mesh.points, cells=mesh.cells, facets=mesh.facets), path)
    return path


def _same_mesh(a: Mesh, b: Mesh) -> bool:
    import dataclasses

    for f in dataclasses.fields(Mesh):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (np.array_equal(x, y) and x.dtype == y.dtype):
                return False
        elif isinstance(x, dict):
            if list(x) != list(y) or not all(np.array_equal(x[k], y[k]) for k in x if isinstance(x[k], np.ndarray)):
                return False
            if any(not isinstance(x[k], np.ndarray) and x[k] != y[k] for k in x):
                return False
        elif x != y:
            return False
    return True


def test_a_read_mesh_is_kept_in_the_cache(tmp_path, monkeypatch):
    """The second read of a file comes from the cache ``meshes`` and equals a parse of it (groups, tags, derived
    groups, dtypes); a damaged entry is parsed again; a changed file is a new entry; caches off still read."""
    from lvuq.fem import mesh as meshmod

    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    src = tmp_path / "m.msh"
    write_mesh(lv_mesh("coarse"), src)
    parsed = meshmod._read_mesh(src, str(src))
    first = read_mesh(src)
    entries = list((tmp_path / "cache" / "meshes").glob("*.npz"))
    assert len(entries) == 1 and _same_mesh(first, parsed)
    calls = []
    monkeypatch.setattr(meshmod, "_read_mesh", lambda *a: calls.append(a) or parsed)
    again = read_mesh(src)
    assert not calls and _same_mesh(again, parsed) and again.source == str(src)
    entries[0].write_bytes(b"not an npz")  # damaged: parsed again and replaced
    assert _same_mesh(read_mesh(src), parsed) and len(calls) == 1
    monkeypatch.undo()
    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    write_mesh(lv_mesh("medium"), src)  # the same path, another mesh
    assert read_mesh(src).n_cells == lv_mesh("medium").n_cells
    assert len(list((tmp_path / "cache" / "meshes").glob("*.npz"))) == 2
    monkeypatch.setenv("LVUQ_CACHE_DIR", "off")
    assert _same_mesh(read_mesh(src), meshmod._read_mesh(src, str(src)))

"""Users' own LV meshes: any orientation, position and length unit, other group names, derived groups.

The facts: a rigidly moved, rescaled or stripped copy of a mesh is the same
LV, so the LV model must give the same QoIs (to solver tolerance), and every
mesh it cannot use is refused at construction with one line naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import SOLVE_RTOL
from lvuq.cli import main
from lvuq.errors import InputError, MeshError
from lvuq.fem.mesh import Mesh, read_mesh, write_mesh
from lvuq.lv.geometry import mesh_info
from lvuq.lv.model import LV_QOIS, LVForwardMap, check_lv_mesh, model_a_means

MESHES = Path(__file__).resolve().parents[1] / "meshes"
COARSE = MESHES / "lv-coarse.msh"


@pytest.fixture(scope="module")
def original():
    return read_mesh(COARSE)


@pytest.fixture(scope="module")
def nominal():
    res = LVForwardMap(COARSE).solve(model_a_means())
    assert res.converged, res.reason
    return res


def _copy(mesh: Mesh, path: Path, points=None, facets=None, vertex_groups=None) -> Path:
    write_mesh(Mesh(points=mesh.points if points is None else points, cells=mesh.cells,
                    facets=mesh.facets if facets is None else facets,
                    vertex_groups=mesh.vertex_groups if vertex_groups is None else vertex_groups), path)
    return path


def _assert_same_qois(res, nominal, rel=SOLVE_RTOL):
    assert res.converged, res.reason
    for k in LV_QOIS:
        assert res.reference_qoi[k] == pytest.approx(nominal.reference_qoi[k], rel=1e-12)
        assert res.qoi[k] == pytest.approx(nominal.qoi[k], rel=rel), k


def test_rotated_translated_copy_gives_the_same_qois(original, nominal, tmp_path):
    R = Rotation.from_rotvec([1.9, -0.7, 0.4]).as_matrix()  # the base normal ends up far from z
    path = _copy(original, tmp_path / "moved.msh", points=original.points @ R.T + [12.0, -3.0, 7.5])
    fm = LVForwardMap(path)
    np.testing.assert_allclose(fm.frame.base_normal, R[:, 2], atol=1e-12)
    res = fm.solve(model_a_means())
    _assert_same_qois(res, nominal)
    # the displacement maps back to the file's frame: the base stays in its plane
    u = fm.mesh_displacement(res.displacement)
    base = np.unique(original.facets["BASE"])
    np.testing.assert_allclose(u[base] @ R[:, 2], 0.0, atol=1e-10)


def test_mm_copy_gives_the_same_qois(original, nominal, tmp_path):
    R = Rotation.from_rotvec([0.3, 2.2, -1.0]).as_matrix()
    path = _copy(original, tmp_path / "mm.msh", points=10.0 * (original.points @ R.T) + [40.0, 5.0, -2.0])
    _assert_same_qois(LVForwardMap(path, units="mm").solve(model_a_means()), nominal)
    # metres: the same mesh, read without a solve
    m_path = _copy(original, tmp_path / "m.msh", points=original.points / 100.0)
    got = check_lv_mesh(m_path, units="m")["reference_qoi"]
    for k in LV_QOIS:
        assert got[k] == pytest.approx(nominal.reference_qoi[k], rel=1e-12)


def test_base_endo_epi_only_copy_gives_the_same_qois(original, nominal, tmp_path):
    path = _copy(original, tmp_path / "bare.msh", vertex_groups={})
    fm = LVForwardMap(path)
    for k in ("ENDORING", "EPIRING", "ENDOPT", "EPIPT"):
        np.testing.assert_array_equal(fm.mesh.vertex_groups[k], original.vertex_groups[k])
    _assert_same_qois(fm.solve(model_a_means()), nominal)
    info = mesh_info(path)
    assert info["derived_groups"] == ["ENDORING", "ENDOPT", "EPIRING", "EPIPT", "MYOCARDIUM"]
    assert info["cell_groups"] == {"DOMAIN": original.n_cells, "MYOCARDIUM": original.n_cells}
    assert main(["mesh", "info", str(path)]) == 0


def _renamed(original, path: Path) -> Path:
    """The coarse mesh with other facet names and only gmsh tags for the base (written by meshio)."""
    blocks = [("tetra", original.cells), ("triangle", original.facets["BASE"]),
              ("triangle", original.facets["ENDO"]), ("triangle", original.facets["EPI"])]
    tags = [np.full(len(c), t, dtype=np.int32) for (_, c), t in zip(blocks, (1, 6, 7, 8))]
    field = {"myocardium": np.array([1, 3]), "endocardium": np.array([7, 2]), "epicardium": np.array([8, 2])}
    meshio.write(path, meshio.Mesh(original.points, blocks, field_data=field,
                                   cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags}),
                 file_format="gmsh22", binary=False)
    return path


def test_groups_by_other_names_and_tags(original, nominal, tmp_path):
    path = _renamed(original, tmp_path / "renamed.msh")
    groups = {"BASE": 6, "ENDO": "endocardium", "EPI": 8, "MYOCARDIUM": "myocardium"}
    got = check_lv_mesh(path, groups=groups)
    assert got["derived_groups"] == ["ENDORING", "ENDOPT", "EPIRING", "EPIPT"]
    for k in LV_QOIS:
        assert got["reference_qoi"][k] == pytest.approx(nominal.reference_qoi[k], rel=1e-12)
    fm = LVForwardMap(path, groups=groups)
    np.testing.assert_allclose(fm.mesh.points, LVForwardMap(COARSE).mesh.points, atol=1e-12)
    assert mesh_info(path, groups=groups)["qoi"] == got["reference_qoi"]


@pytest.mark.parametrize("groups, needle", [
    (None, r"renamed\.msh: the LV model needs facet groups BASE, ENDO, EPI; missing BASE, ENDO, EPI"
           r".*facet groups in the mesh: 6, endocardium, epicardium"),
    ({"BASE": 6, "ENDO": "endocardum", "EPI": 8},
     r"renamed\.msh: groups: ENDO = 'endocardum': no facet group 'endocardum'; did you mean 'endocardium'\? "
     r"facet groups in the mesh: 6, endocardium, epicardium"),
    ({"BASE": 9, "ENDO": "endocardium", "EPI": 8},
     r"BASE = 9: no facet group with gmsh physical tag 9; facet tags in the mesh: 6 \(6\), 7 \(endocardium\)"),
    ({"ENDOO": "endocardium"}, r"unknown LV group 'ENDOO'; did you mean 'ENDO'\? allowed: BASE, ENDO"),
    ({"ENDO": 1.5}, r"ENDO = 1.5: a group name \(string\) or a gmsh physical tag"),
])
def test_bad_groups_are_one_line_errors(original, tmp_path, groups, needle):
    path = _renamed(original, tmp_path / "renamed.msh")
    with pytest.raises(MeshError, match=needle) as err:
        LVForwardMap(path, groups=groups)
    assert "\n" not in str(err.value)


def test_unusable_meshes_fail_at_construction(original, tmp_path):
    with pytest.raises(MeshError, match=r"nope\.msh: no such mesh file"):
        LVForwardMap(tmp_path / "nope.msh")
    (tmp_path / "text.msh").write_text("not a mesh\n")
    with pytest.raises(MeshError, match=r"text\.msh: cannot read mesh"):
        LVForwardMap(tmp_path / "text.msh")
    with pytest.raises(InputError, match=r"units = 'inch' is unknown; allowed: cm, mm, m"):
        check_lv_mesh(COARSE, units="inch")
    ring = dict(original.vertex_groups, ENDORING=original.vertex_groups["ENDOPT"])
    with pytest.raises(MeshError, match=r"vertex group 'ENDORING': 1 of 1 vertices are not on both BASE and ENDO"):
        LVForwardMap(_copy(original, tmp_path / "ring.msh", vertex_groups=ring))
    two = dict(original.vertex_groups, EPIPT=original.vertex_groups["EPIRING"][:2])
    with pytest.raises(MeshError, match=r"vertex group 'EPIPT' must be one vertex of EPI \(has 2\)"):
        check_lv_mesh(_copy(original, tmp_path / "two.msh", vertex_groups=two))


def test_fibers_not_computable_fail_at_construction(original, tmp_path):
    # ENDO and EPI the same surface: the transmural Laplace problem has no solution
    facets = dict(original.facets, EPI=original.facets["ENDO"])
    path = _copy(original, tmp_path / "same.msh", facets=facets, vertex_groups={})
    with pytest.raises(MeshError, match=r"same\.msh: .*ENDO"):
        LVForwardMap(path)


def test_check_lv_mesh_summary_is_json(tmp_path):
    got = check_lv_mesh(COARSE)
    assert json.loads(json.dumps(got)) == got
    assert got["base_normal"] == [0.0, 0.0, 1.0] and got["units"] == "cm"
    assert got["base_offset"] == 0.0  # the base is the plane z = 0
    assert got["n_vertices"] == 1200 and got["derived_groups"] == ["MYOCARDIUM"]


def test_dead_load_pressure_inflates_less(nominal):
    """A dead load acts on the reference area; the follower pressure on the larger current one."""
    dead = LVForwardMap(COARSE, follower=False).solve(model_a_means())
    assert dead.converged, dead.reason
    assert dead.reference_qoi["cavity_volume"] < dead.qoi["cavity_volume"] < nominal.qoi["cavity_volume"]

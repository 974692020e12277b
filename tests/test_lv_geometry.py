"""The idealised LV: shape parameters, the mesher, the shipped meshes and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lvuq.cli import main
from lvuq.errors import InputError
from lvuq.fem.mesh import boundary_faces, read_mesh, signed_volumes
from lvuq.lv.geometry import RESOLUTIONS, SPEC_QOIS, lv_mesh, lv_shape, mesh_info
from lvuq.lv.qoi import LVGeometry, lv_qois

MESHES = Path(__file__).resolve().parents[1] / "meshes"


@pytest.fixture(scope="module")
def meshes():
    return {res: read_mesh(MESHES / f"lv-{res}.msh") for res in RESOLUTIONS}


def test_shape_solves_the_spec_qois_with_base_above_equator():
    s = lv_shape()
    for k, v in s.exact_qois().items():
        assert v == pytest.approx(SPEC_QOIS[k], rel=1e-12)
    assert 0 < s.h < s.l_endo  # base plane above the equator, below the top of the spheroid
    assert s.r_endo < s.r_epi and s.l_endo < s.l_epi


def test_shipped_meshes_are_current_and_match_spec(meshes):
    for res, mesh in meshes.items():
        fresh = lv_mesh(res)  # the files are what the generator makes now
        np.testing.assert_array_equal(mesh.cells, fresh.cells)
        np.testing.assert_allclose(mesh.points, fresh.points, rtol=0, atol=1e-12)
        q = lv_qois(LVGeometry.from_mesh(mesh), mesh.points)
        for k, v in SPEC_QOIS.items():
            assert abs(q[k] - v) <= 0.03 * v, (res, k, q[k])
        assert (MESHES / f"lv-{res}.msh").stat().st_size < 8e6


def test_medium_is_paper_size(meshes):
    m = meshes["medium"]
    assert 4400 <= m.n_vertices <= 4700 and 17500 <= m.n_cells <= 18500


def test_qois_converge_under_refinement(meshes):
    exact = lv_shape().exact_qois()
    err = {res: {k: abs(v - exact[k]) for k, v in lv_qois(LVGeometry.from_mesh(m), m.points).items()}
           for res, m in meshes.items()}
    for k in ("cavity_volume", "wall_volume"):  # second order: each step shrinks the error > 3x
        assert err["fine"][k] < err["medium"][k] / 3 < err["coarse"][k] / 9
    for k in ("apex_lengthening", "wall_thickness"):  # apex points and rings lie on the smooth surfaces
        assert max(e[k] for e in err.values()) < 1e-12


def test_vertices_lie_on_the_spheroids_and_base_plane(meshes):
    s = lv_shape()
    m = meshes["medium"]
    for surf, r, l in (("ENDO", s.r_endo, s.l_endo), ("EPI", s.r_epi, s.l_epi)):
        p = m.points[np.unique(m.facets[surf])]
        np.testing.assert_allclose((p[:, 0] ** 2 + p[:, 1] ** 2) / r**2 + (p[:, 2] + s.h) ** 2 / l**2, 1, atol=1e-12)
    assert np.all(m.points[np.unique(m.facets["BASE"]), 2] == 0.0)
    assert np.all(m.points[:, 2] <= 0.0)
    np.testing.assert_allclose(m.points[m.vertex_groups["EPIPT"][0]], [0, 0, -s.h - s.l_epi])


def test_groups_cover_the_boundary_and_cells_are_positive():
    m = lv_mesh(n_vertices=3000)
    assert abs(m.n_vertices - 3000) < 150
    assert np.all(signed_volumes(m.points, m.cells) > 0)
    faces, keys = boundary_faces(m.cells, m.n_vertices)
    named = np.concatenate([m.facets[k] for k in ("BASE", "ENDO", "EPI")])
    assert len(named) == len(faces)
    s = np.sort(named, axis=1).astype(np.int64)
    np.testing.assert_array_equal(np.sort((s[:, 0] * m.n_vertices + s[:, 1]) * m.n_vertices + s[:, 2]), keys)
    # conforming: no face is shared by more than two cells, and the faces seen once are
    # exactly the named boundary (a hanging face inside would be seen once but not named)
    all_faces = np.sort(m.cells[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(all_faces, axis=0, return_counts=True)
    assert counts.max() == 2 and np.sum(counts == 1) == len(faces)


def test_target_size_and_layers():
    m = lv_mesh(n_vertices=8000, layers=4)
    assert abs(m.n_vertices - 8000) < 400
    ring = m.vertex_groups["ENDORING"]
    assert m.n_vertices % 5 == 0 and len(np.unique(m.facets["BASE"])) == 5 * len(ring)


def test_unknown_resolution_lists_known():
    with pytest.raises(InputError, match="unknown mesh resolution 'huge'; known: coarse, medium, fine"):
        lv_mesh("huge")
    with pytest.raises(InputError, match="exactly one"):
        lv_mesh("coarse", n_vertices=10)


def test_cli_generate_and_info(tmp_path, capsys):
    assert main(["mesh", "generate", "--out", str(tmp_path), "--resolution", "coarse"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert written["coarse"]["n_vertices"] == read_mesh(tmp_path / "lv-coarse.msh").n_vertices
    assert main(["mesh", "info", str(tmp_path / "lv-coarse.msh")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["facet_groups"].keys() == {"BASE", "ENDO", "EPI"}
    assert info["vertex_groups"]["ENDOPT"] == 1
    assert info["derived_groups"] == ["MYOCARDIUM"]  # the file names every other LV group
    assert info["base_normal"] == [0.0, 0.0, 1.0] and info["units"] == "cm"
    assert abs(info["deviation"]["cavity_volume"]) < 0.03
    assert info == mesh_info(tmp_path / "lv-coarse.msh")
    assert main(["mesh", "info", str(tmp_path / "missing.msh")]) == 2
    assert "missing.msh: no such mesh file" in capsys.readouterr().err
    assert main(["mesh", "generate", "--out", str(tmp_path), "--resolution", "huge"]) == 2


@pytest.mark.slow
def test_benchmark_size_mesh():
    m = lv_mesh(n_vertices=100_000)
    assert abs(m.n_vertices - 100_000) < 2000
    q = lv_qois(LVGeometry.from_mesh(m), m.points)
    assert q["cavity_volume"] == pytest.approx(170.0, rel=1e-3)

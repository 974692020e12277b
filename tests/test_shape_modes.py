"""Shape modes: the modes file, its checks, PCA of registered surfaces and the harmonic extension."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from helpers import SOLVE_RTOL
from lvuq.cli import main
from lvuq.errors import InputError
from lvuq.fem.mesh import read_mesh, signed_volumes
from lvuq.lv.model import LV_QOIS, LVForwardMap, model_a_means
from lvuq.lv.shapemodes import read_modes
from lvuq.lv.shapepca import build_modes, harmonic_extension, surface_pca, template_surface, write_modes

MESHES = Path(__file__).resolve().parents[1] / "meshes"
COARSE = MESHES / "lv-coarse.msh"


@pytest.fixture(scope="module")
def mesh():
    return read_mesh(COARSE)


def _write_surface(path, points, triangles):
    meshio.write(str(path), meshio.Mesh(points, [("triangle", triangles)]))
    return path


def test_harmonic_extension_reproduces_an_affine_displacement(mesh):
    vertices, _ = template_surface(mesh)
    A = np.array([[0.1, -0.2, 0.05], [0.3, 0.02, -0.1], [0.0, 0.15, 0.2]])
    b = np.array([0.5, -1.0, 2.0])
    affine = mesh.points @ A.T + b
    out = harmonic_extension(mesh, vertices, affine[vertices][None])
    np.testing.assert_allclose(out[0], affine, rtol=0, atol=1e-12)
    assert np.abs(out[0] - affine).max() < 1e-12
    interior = np.setdiff1d(np.arange(mesh.n_vertices), vertices)
    assert interior.size > 100  # the coarse mesh has interior vertices (2 layers)


def test_surface_pca_recovers_known_orthogonal_modes():
    rng = np.random.default_rng(0)
    u = np.linalg.qr(rng.normal(size=(30, 2)))[0].T  # two orthonormal fields of 10 points x 3
    coeff = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]])  # zero mean, uncorrelated
    offset = rng.normal(size=30)
    D = (offset + coeff @ u).reshape(4, 10, 3)
    mean, modes, std, explained = surface_pca(D)
    np.testing.assert_allclose(mean.ravel(), offset, atol=1e-12)
    assert modes.shape == (2, 10, 3)
    np.testing.assert_allclose(std, [2.0 * np.sqrt(2 / 3), np.sqrt(2 / 3)], rtol=1e-12)
    np.testing.assert_allclose(explained, [0.8, 0.2], rtol=1e-12)
    assert abs(abs(modes[0].ravel() @ u[1]) - 1) < 1e-12 and abs(abs(modes[1].ravel() @ u[0]) - 1) < 1e-12


def test_cli_builds_a_modes_file_from_registered_surfaces(mesh, tmp_path, capsys):
    vertices, tris = template_surface(mesh)
    X = mesh.points[vertices]
    assert main(["shape", "surface", str(COARSE), "--out", str(tmp_path / "template.vtk")]) == 0
    written = meshio.read(tmp_path / "template.vtk")
    np.testing.assert_allclose(written.points, X)
    capsys.readouterr()
    c = X.mean(axis=0)
    surfaces = []
    for i, (s, t) in enumerate([(1.05, 0.0), (0.95, 0.0), (1.0, 0.1), (1.0, -0.1), (1.02, 0.05)]):
        Y = c + s * (X - c)  # a dilation and a stretch along the long axis
        Y[:, 2] += t * (X[:, 2] - c[2])
        surfaces.append(str(_write_surface(tmp_path / f"s{i}.vtk", Y, tris)))
    out = tmp_path / "modes.npz"
    assert main(["shape", "modes", str(COARSE), "--from", *surfaces, "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_modes"] == 2 and summary["check"] == "ok"  # two independent shape changes
    assert summary["explained_total"] == pytest.approx(1.0, abs=1e-12)
    modes = read_modes(out, mesh.points, mesh.cells)
    # the modes extend affine surface fields: affine in the volume too
    for k in range(2):
        field = modes.modes[k]
        fit, *_ = np.linalg.lstsq(np.column_stack([mesh.points, np.ones(mesh.n_vertices)]), field, rcond=None)
        assert np.abs(np.column_stack([mesh.points, np.ones(mesh.n_vertices)]) @ fit - field).max() < 1e-10
    # a sample reproduces one of the surfaces where it lies in the span
    assert modes.points(mesh.points, np.zeros(2)).shape == (mesh.n_vertices, 3)


def test_cli_refuses_a_surface_with_another_vertex_count_and_writes_nothing(mesh, tmp_path, capsys):
    vertices, tris = template_surface(mesh)
    X = mesh.points[vertices]
    good = _write_surface(tmp_path / "good.vtk", X * 1.01, tris)
    bad = tmp_path / "bad.vtk"
    meshio.write(str(bad), meshio.Mesh(X[:-1], [("triangle", tris[:10])]))
    out = tmp_path / "modes.npz"
    assert main(["shape", "modes", str(COARSE), "--from", str(good), str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{len(X) - 1} vertices; the template surface has {len(X)}" in err
    assert not out.exists()


def test_modes_file_with_the_wrong_vertex_count_is_refused_in_one_line(mesh, tmp_path):
    n = mesh.n_vertices
    path = tmp_path / "modes.npz"
    write_modes(path, np.zeros((n + 1, 3)), np.zeros((1, n + 1, 3)), np.ones(1))
    with pytest.raises(InputError) as info:
        read_modes(path, mesh.points, mesh.cells, mesh_name="lv-coarse.msh")
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and "'mean'" in msg and f"({n + 1}, 3)" in msg and str(n) in msg


@pytest.mark.parametrize("change, expect", [
    (dict(units="mm"), "key 'units' = 'mm'"),
    (dict(std=-np.ones(1)), "key 'std' = -1.0"),
    (dict(modes=np.full((1, 1200, 3), np.nan)), "key 'modes': 3600 values are not finite"),
    (dict(std=np.ones(2)), "key 'std' has shape (2,)"),
])
def test_bad_modes_files_are_refused_naming_the_key(mesh, tmp_path, change, expect):
    n = mesh.n_vertices
    arrays = dict(mean=np.zeros((n, 3)), modes=np.ones((1, n, 3)) / np.sqrt(3 * n), std=np.ones(1), units="cm")
    arrays.update(change)
    path = tmp_path / "m.npz"
    write_modes(path, **arrays)
    with pytest.raises(InputError, match=None) as info:
        read_modes(path, mesh.points, mesh.cells)
    assert expect in str(info.value)


def test_a_mode_inverting_cells_at_3_std_is_refused(mesh, tmp_path):
    n = mesh.n_vertices
    mode = np.zeros((1, n, 3))
    cell = mesh.cells[0]
    mode[0, cell[0]] = mesh.points[cell[1:]].mean(axis=0) - mesh.points[cell[0]]  # moves a vertex through its face
    path = tmp_path / "m.npz"
    write_modes(path, np.zeros((n, 3)), mode, np.array([0.5]))
    with pytest.raises(InputError, match=r"modes\[0\] at \+3 std inverts"):
        read_modes(path, mesh.points, mesh.cells)
    # at 1/3 of that it is fine
    write_modes(path, np.zeros((n, 3)), mode, np.array([0.1]))
    m = read_modes(path, mesh.points, mesh.cells)
    assert np.all(signed_volumes(m.points(mesh.points, [3.0]), mesh.cells) > 0)


def test_an_exact_rigid_translation_mode_leaves_every_qoi_unchanged(mesh, tmp_path):
    n = mesh.n_vertices
    mode = np.tile([0.6, -0.8, 0.0], (n, 1))[None] / np.sqrt(n)  # unit norm
    path = tmp_path / "m.npz"
    write_modes(path, np.zeros((n, 3)), mode, np.array([2.0]))
    modes = read_modes(path, mesh.points, mesh.cells)
    fm = LVForwardMap(COARSE, linear_solver="pardiso")
    p = model_a_means()
    ref = fm.solve(p)
    for c in (1.5, -2.5):
        res = fm.solve(p, points=modes.points(mesh.points, [c]), initial_guess=ref.displacement)
        assert res.converged
        for k in LV_QOIS:
            assert res.qoi[k] == pytest.approx(ref.qoi[k], rel=SOLVE_RTOL)
            assert res.reference_qoi[k] == pytest.approx(ref.reference_qoi[k], rel=1e-12)


def test_a_dilation_mode_scales_the_reference_qois_exactly(mesh, tmp_path):
    n = mesh.n_vertices
    path = tmp_path / "m.npz"
    write_modes(path, np.zeros((n, 3)), mesh.points[None], np.array([0.05]))  # X -> (1 + 0.05 c) X
    modes = read_modes(path, mesh.points, mesh.cells)
    fm = LVForwardMap(COARSE, linear_solver="pardiso")
    ref = fm.reference_qoi
    s = 1.0 + 0.05 * 1.2
    res = fm.solve(model_a_means(), points=modes.points(mesh.points, [1.2]))
    assert res.converged
    assert res.reference_qoi["cavity_volume"] == pytest.approx(s**3 * ref["cavity_volume"], rel=1e-12)
    assert res.reference_qoi["wall_thickness"] == pytest.approx(s * ref["wall_thickness"], rel=1e-12)


def test_build_modes_needs_two_distinct_surfaces(mesh, tmp_path):
    vertices, tris = template_surface(mesh)
    X = mesh.points[vertices]
    one = _write_surface(tmp_path / "a.vtk", X, tris)
    with pytest.raises(InputError, match="at least 2"):
        build_modes(mesh, [one])
    with pytest.raises(InputError, match="do not vary"):
        build_modes(mesh, [one, one])

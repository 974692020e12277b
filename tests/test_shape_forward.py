"""Per-sample geometry in the LV forward map: moved vertices on one topology, reuse kept."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lvuq.fem.assembly import Space, cell_inverses
from lvuq.fibers.ldrb import ldrb
from lvuq.fibers.ldrbmoving import MovingLDRB
from lvuq.lv.ellipsoid import EllipsoidFamily
from lvuq.lv.model import LV_QOIS, LVForwardMap, model_a_means

MESHES = Path(__file__).resolve().parents[1] / "meshes"
FAMILY = EllipsoidFamily("coarse")
SHAPE = {"cavity_volume_0": 180.0, "wall_thickness_0": 0.75, "apex_lengthening_0": 1.05,
         "wall_volume_0": 120.0, "truncation_height": 2.2}


def _rel(a, b):
    return max(abs(a[k] / b[k] - 1.0) for k in LV_QOIS)


@pytest.fixture(scope="module")
def fixed():
    """The fixed-mesh forward map of the shipped file, with a direct (deterministic) solver."""
    return LVForwardMap(MESHES / "lv-coarse.msh", linear_solver="pardiso")


@pytest.fixture(scope="module")
def moving():
    return LVForwardMap(FAMILY.mesh(), linear_solver="pardiso")


def test_default_shape_sample_equals_the_fixed_mesh_solve(fixed, moving):
    p = model_a_means()
    want = fixed.solve(p)
    got = moving.solve(p, points=FAMILY.points())
    assert want.converged and got.converged
    assert _rel(got.qoi, want.qoi) < 1e-10
    assert _rel(got.reference_qoi, want.reference_qoi) < 1e-12


def test_moved_sample_equals_a_map_built_on_the_moved_mesh(moving):
    p = model_a_means()
    got = moving.solve(p, points=FAMILY.points(SHAPE))
    fresh = LVForwardMap(FAMILY.mesh(SHAPE), linear_solver="pardiso").solve(p)
    assert got.converged and fresh.converged
    # LDRB by CG (relative residual 1e-10) against direct solves: agreement far below 1e-3
    assert _rel(got.qoi, fresh.qoi) < 1e-7
    assert _rel(got.reference_qoi, fresh.reference_qoi) < 1e-12
    assert got.reference_qoi["wall_thickness"] == pytest.approx(0.75, abs=1e-12)
    # and it differs from the template's
    assert abs(got.qoi["cavity_volume"] / moving.solve(p).qoi["cavity_volume"] - 1) > 1e-3


def test_reuse_carries_over_and_the_template_state_comes_back(moving):
    p = model_a_means()
    template = moving.solve(p)
    pattern, solver = moving.space.pattern, moving.linear_solver
    moved = moving.solve(p, points=FAMILY.points(SHAPE), initial_guess=template.displacement)
    assert moved.converged
    assert moving.space.pattern is pattern and moving.linear_solver is solver  # sparsity, analysis kept
    assert moving.space.mesh.cells is moving._mover.template.lv_mesh.mesh.cells
    again = moving.solve(p)  # points=None: the mesh's own vertices, exactly
    assert again.qoi == template.qoi and again.reference_qoi == template.reference_qoi


def test_rigid_motion_of_the_points_leaves_every_qoi_unchanged(moving):
    p = model_a_means()
    x = FAMILY.points(SHAPE)
    ref = moving.solve(p, points=x)
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = moving.solve(p, points=x @ R.T + np.array([3.0, -1.0, 2.5]))
    assert moved.converged
    assert _rel(moved.qoi, ref.qoi) < 1e-8
    assert _rel(moved.reference_qoi, ref.reference_qoi) < 1e-12


def test_invalid_points_fail_the_sample_with_the_reason(moving):
    p = model_a_means()
    x = FAMILY.points().copy()
    cell = moving.mesh.cells[10]
    x[cell[0]] = x[cell[1:]].mean(axis=0) * 2 - x[cell[0]]  # reflect a vertex through its opposite face: inverted
    res = moving.solve(p, points=x)
    assert not res.converged and "non-positive volume" in res.reason and "\n" not in res.reason
    assert all(np.isnan(v) for v in res.qoi.values())
    assert moving.solve(p).converged  # the map is back at its own mesh


def test_moved_space_equals_a_space_built_on_the_moved_mesh():
    for element in ("P1", "P2"):
        mesh = FAMILY.mesh()
        moved_mesh = replace(mesh, points=FAMILY.points(SHAPE))
        space = Space(mesh, element)
        moved, fresh = space.moved(moved_mesh), Space(moved_mesh, element)
        assert moved.pattern is space.pattern and moved.topology_cache is space.topology_cache
        for name in ("node_points", "inv_jac", "det_jac", "grads", "dx"):
            np.testing.assert_allclose(getattr(moved, name), getattr(fresh, name), rtol=1e-11, atol=1e-13)


def test_a_moved_spaces_facets_reuse_the_topology_and_equal_facets_built_afresh():
    from lvuq.mechanics.kernels_assembly import facet_data

    for element in ("P1", "P2"):
        mesh = FAMILY.mesh()
        moved_mesh = replace(mesh, points=FAMILY.points(SHAPE))
        space = Space(mesh, element)
        for name in ("ENDO", "BASE"):
            tri = mesh.facet_group(name)
            fs0, pos0 = facet_data(space, name, tri)
            moved = space.moved(moved_mesh)
            fs, pos = facet_data(moved, name, tri)
            fresh, fresh_pos = facet_data(Space(moved_mesh, element), name, tri)
            assert fs.topology is fs0.topology and pos is pos0  # kept, not rebuilt
            assert fresh.topology is not fs0.topology
            np.testing.assert_array_equal(pos, fresh_pos)
            for attr in ("cell", "values", "dofs"):
                np.testing.assert_array_equal(getattr(fs, attr), getattr(fresh, attr))
            for attr in ("grads", "normal_da", "da"):
                np.testing.assert_allclose(getattr(fs, attr), getattr(fresh, attr), rtol=1e-11, atol=1e-13)
            assert abs(fs.area / fs0.area - 1.0) > 1e-3  # the geometry did move


def test_cofactor_inverses_equal_numpy_inverses():
    mesh = FAMILY.mesh(SHAPE)
    inv, det = cell_inverses(mesh.points, mesh.cells)
    jac = np.swapaxes(mesh.points[mesh.cells][:, 1:] - mesh.points[mesh.cells][:, :1], 1, 2)
    np.testing.assert_allclose(inv, np.linalg.inv(jac), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(det, np.linalg.det(jac), rtol=1e-12)


def test_moving_ldrb_equals_ldrb_of_the_moved_mesh():
    mesh = FAMILY.mesh()
    solver = MovingLDRB(mesh)
    rng = np.random.default_rng(7)
    for _ in range(3):
        p = {k: v * (1 + rng.uniform(-0.1, 0.1)) for k, v in FAMILY.defaults().items()}
        x = FAMILY.points(p)
        got = solver.axes(x)
        want = ldrb(replace(mesh, points=x), 0.0, 0.0, 0.0, 0.0)
        assert 0 < max(solver.iterations) <= solver.refactor_after  # CG on the kept factors
        for name in ("phi", "psi", "f", "s", "n"):
            np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-8)


def test_p2_map_moves_its_p1_start_too():
    fm = LVForwardMap(FAMILY.mesh(), element="P2", linear_solver="pardiso")
    p = model_a_means()
    got = fm.solve(p, points=FAMILY.points(SHAPE))
    fresh = LVForwardMap(FAMILY.mesh(SHAPE), element="P2", linear_solver="pardiso").solve(p)
    assert got.converged and fresh.converged
    assert got.solution.warm_start == "P1"
    assert _rel(got.qoi, fresh.qoi) < 1e-7


def test_moved_sample_with_catalogue_qois_and_a_pv_curve_equals_a_fresh_map():
    qois = ["cavity_volume", "fiber_strain_endo", "fiber_stress_mid", "gls", "gcs", "twist", "pv_volume"]
    kw = dict(linear_solver="pardiso", qois=qois, pv_points=2)
    moving = LVForwardMap(FAMILY.mesh(), **kw)
    p = model_a_means()
    got = moving.solve(p, points=FAMILY.points(SHAPE))
    fresh = LVForwardMap(FAMILY.mesh(SHAPE), **kw).solve(p)
    assert got.converged and fresh.converged
    for q in qois:
        np.testing.assert_allclose(got.qoi[q], fresh.qoi[q], rtol=1e-6, atol=1e-9)
    assert got.reference_qoi.keys() == fresh.reference_qoi.keys()
    for q, v in fresh.reference_qoi.items():
        assert got.reference_qoi[q] == pytest.approx(v, rel=1e-12)

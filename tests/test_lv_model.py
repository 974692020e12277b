"""The LV forward model: nominal solves, mesh convergence, invariance, warm starts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lvuq.fem.mesh import Mesh, read_mesh
from lvuq.fibers.ldrb import ldrb
from lvuq.lv.model import LV_QOIS, LVForwardMap, model_a_means
from lvuq.lv.qoi import LVGeometry, lv_qois
from lvuq.mechanics.guccione import Guccione
from lvuq.mechanics import solve
from lvuq.mechanics.problem import MechanicsProblem, Pressure, Robin

MESHES = Path(__file__).resolve().parents[1] / "meshes"


@pytest.fixture(scope="module")
def coarse_map():
    return LVForwardMap(MESHES / "lv-coarse.msh")


def test_nominal_lv_inflates(coarse_map):
    res = coarse_map.solve(model_a_means())
    assert res.converged, res.reason
    ref, q = res.reference_qoi, res.qoi
    assert set(q) == set(LV_QOIS)
    # filling: the cavity grows, the wall thins at the base and at the apex
    assert q["cavity_volume"] > 1.2 * ref["cavity_volume"]
    assert q["wall_thickness"] < ref["wall_thickness"]
    assert q["apex_lengthening"] < ref["apex_lengthening"]
    # nearly incompressible wall (K = 10 kPa against stresses of a few kPa): volume within 20%
    assert abs(q["wall_volume"] / ref["wall_volume"] - 1) < 0.2


def test_stiffer_material_inflates_less(coarse_map):
    soft = coarse_map.solve(dict(model_a_means(), C=0.9)).qoi["cavity_volume"]
    stiff = coarse_map.solve(dict(model_a_means(), C=1.3)).qoi["cavity_volume"]
    assert stiff < soft


def test_warm_start_equals_cold_start_with_fewer_iterations(coarse_map):
    p0 = model_a_means()
    base = coarse_map.solve(p0)
    p1 = dict(p0, bff=7.0, alpha_endo=55.0)
    cold = coarse_map.solve(p1)
    warm = coarse_map.solve(p1, initial_guess=base.displacement)
    assert cold.converged and warm.converged
    assert warm.newton_iterations < cold.newton_iterations
    for k in LV_QOIS:
        assert warm.qoi[k] == pytest.approx(cold.qoi[k], rel=1e-7)


def test_fiber_perturbation_zero_is_identity(coarse_map):
    p = model_a_means()
    zero = np.zeros(coarse_map.n_vertices)
    f0, f1 = coarse_map.fibers(p), coarse_map.fibers(p, zero)
    for name in ("f", "s", "n"):
        assert np.array_equal(getattr(f0, name), getattr(f1, name))
    a = coarse_map.solve(p).qoi
    b = coarse_map.solve(p, fiber_angle=zero).qoi
    for k in LV_QOIS:  # equal up to the Newton tolerance (the linear solver keeps state)
        assert b[k] == pytest.approx(a[k], rel=1e-8)


def test_failed_solve_reports_reason(coarse_map):
    # a wall a million times too soft: elements invert at the first increments
    res = coarse_map.solve(dict(model_a_means(), C=1e-5, K=1e-3))
    assert not res.converged and res.reason
    assert all(np.isnan(v) for v in res.qoi.values())


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_rigid_rotation_invariance():
    """Rotating mesh, fibers and loads together leaves the QoIs unchanged.

    Base spring on all components and the endocardial pressure: no condition
    tied to a coordinate axis, so the rotated problem is the same problem.
    """
    mesh = read_mesh(MESHES / "lv-coarse.msh")
    fib = ldrb(mesh)
    mat = Guccione.model_a_mean()
    R = _rotation(np.random.default_rng(3))
    rotated = Mesh(mesh.points @ R.T, mesh.cells, mesh.facets, mesh.vertex_groups, source="rotated")
    out = []
    for m, fields in ((mesh, (fib.f, fib.s, fib.n)), (rotated, tuple(v @ R.T for v in (fib.f, fib.s, fib.n)))):
        prob = MechanicsProblem(m, mat, fields, "P1", [Pressure("ENDO", 2.0), Robin("BASE", 1.0)])
        sol = solve(prob, load_steps=4)
        assert sol.converged, sol.reason
        out.append(lv_qois(LVGeometry.from_mesh(m), m.points + prob.vertex_displacement(sol.u)))
    for k in LV_QOIS:
        assert out[1][k] == pytest.approx(out[0][k], rel=1e-8)


@pytest.mark.slow
def test_nominal_lv_converges_on_every_shipped_mesh():
    for name in ("coarse", "medium", "fine"):
        res = LVForwardMap(MESHES / f"lv-{name}.msh").solve(model_a_means())
        assert res.converged, (name, res.reason)


@pytest.mark.slow
def test_nominal_lv_qois_converge_under_uniform_refinement():
    """P1 on a uniformly refined family (h halved: 4x surface points, 2x layers).

    The shipped meshes are not one refinement family (fine adds a layer), so
    convergence is shown on lv_mesh(n_vertices, layers) with L = 1, 2, 4.
    Measured: cavity volume 365.0, 381.8, 387.7; wall thickness 0.4867,
    0.4813, 0.4792. The apex lengthening (a point value at the apex, where
    the LDRB frame degenerates) and the wall volume (a 0.2% effect of the
    compressibility) converge slowly with P1: their changes stay about equal
    from level to level but are small (3% and 0.2%).
    """
    from lvuq.lv.geometry import lv_mesh

    q = [LVForwardMap(lv_mesh(n_vertices=s * (layers + 1), layers=layers)).solve(model_a_means()).qoi
         for layers, s in ((1, 400), (2, 1600), (4, 6400))]
    for k in ("cavity_volume", "wall_thickness"):
        d1, d2 = abs(q[1][k] - q[0][k]), abs(q[2][k] - q[1][k])
        assert d2 < d1 / 1.5, (k, d1, d2)
    assert abs(q[2]["apex_lengthening"] / q[1]["apex_lengthening"] - 1) < 0.04
    assert abs(q[2]["wall_volume"] / q[1]["wall_volume"] - 1) < 0.005


def test_nominal_lv_converges_on_medium_mesh():
    res = LVForwardMap(MESHES / "lv-medium.msh").solve(model_a_means())
    assert res.converged, res.reason


def test_p2_cold_solve_starts_from_p1_and_agrees_with_load_stepping_from_zero():
    """A cold P2 solve starts from the sample's P1 solution (interpolated); its result is the P2 one."""
    from lvuq.lv.geometry import lv_mesh

    fm = LVForwardMap(lv_mesh(n_vertices=800, layers=1), element="P2")
    p = dict(model_a_means(), C=1.2, bff=6.0)
    res = fm.solve(p)
    assert res.converged, res.reason
    assert res.solution.warm_start == "P1" and res.solution.load_factors == [1.0]
    problem = fm.problem(p)
    ref = solve(problem, load_steps=4, linear_solver="lu")  # P2 from zero, exact linear solves
    assert ref.converged and len(ref.load_factors) > 1
    assert np.abs(res.displacement - ref.u).max() <= 1e-8 * np.abs(ref.u).max()
    qref = lv_qois(fm.geometry, fm.mesh.points + problem.vertex_displacement(ref.u))
    for k in LV_QOIS:
        assert res.qoi[k] == pytest.approx(qref[k], rel=1e-8)
    warm = fm.solve(dict(p, C=1.25), initial_guess=res.displacement)
    cold = fm.solve(dict(p, C=1.25))
    assert warm.solution.warm_start == "used" and cold.solution.warm_start == "P1"
    for k in LV_QOIS:
        assert warm.qoi[k] == pytest.approx(cold.qoi[k], rel=1e-8)

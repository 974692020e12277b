"""Holzapfel-Ogden (Nolan et al. 2014 form): cited defaults, tension-only fibers and sheets, the
isochoric split in the isotropic term only, LV solves at 2 kPa on the shipped meshes, and the sheet
angles that matter for this law (and not for Guccione's transversely isotropic one)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lvuq.fibers.ldrb import DEFAULT_ANGLES
from lvuq.fem.generate import box
from lvuq.lv.model import LVForwardMap, material_inputs
from lvuq.mechanics import Dirichlet, HolzapfelOgden, MechanicsProblem, first_piola, tangent

ROOT = Path(__file__).resolve().parents[1]
HO = HolzapfelOgden.defaults()


def test_defaults_are_holzapfel_ogden_2009_table_1():
    assert HO.parameters() == {"a": 0.059, "b": 8.023, "a_f": 18.472, "b_f": 16.026, "a_s": 2.481, "b_s": 11.120,
                               "a_fs": 0.216, "b_fs": 11.436, "K": 10.0}
    assert material_inputs("holzapfel-ogden") == HO.parameters()


def _frame(seed=5):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return Q


def _in_frame(R, local):
    return R @ np.asarray(local, dtype=float) @ R.T


def test_fibers_and_sheets_in_compression_contribute_nothing():
    """With I4f < 1 and I4s < 1 the fiber and sheet parameters do not change stress or tangent."""
    R = _frame()
    other = dataclasses.replace(HO, a_f=100.0, b_f=1.0, a_s=50.0, b_s=2.0)
    compressed = _in_frame(R, [[0.9, 0.0, 0.05], [0.0, 0.95, 0.0], [0.02, 0.0, 1.2]])
    Cl = (compressed @ R).T @ (compressed @ R)
    assert Cl[0, 0] < 1 and Cl[1, 1] < 1
    np.testing.assert_array_equal(first_piola(other, compressed, R), first_piola(HO, compressed, R))
    np.testing.assert_array_equal(tangent(other, compressed, R), tangent(HO, compressed, R))
    # the check can fail: stretched fibers (I4f > 1) do feel a_f
    stretched = _in_frame(R, np.diag([1.1, 0.95, 0.96]))
    assert np.abs(first_piola(other, stretched, R) - first_piola(HO, stretched, R)).max() > 1.0


def test_compiled_kernels_ignore_compressed_fibers_too():
    """The same on the FE residual and tangent (compiled kernels), for a homogeneous compression of a box."""
    mesh = box(2, 2, 2, distort=0.2, rng=2)
    R = _frame(1)
    F = _in_frame(R, np.diag([0.92, 0.9, 1.25]))
    u = (mesh.points @ (F - np.eye(3)).T).ravel()
    fib = (R[:, 0], R[:, 1], R[:, 2])
    pbs = [MechanicsProblem(mesh, m, fib, "P1", [Dirichlet("LEFT")])
           for m in (HO, dataclasses.replace(HO, a_f=100.0, a_s=50.0, b_s=2.0))]
    np.testing.assert_array_equal(pbs[0].residual(u), pbs[1].residual(u))
    np.testing.assert_array_equal(pbs[0].jacobian(u).toarray(), pbs[1].jacobian(u).toarray())


def test_isotropic_term_is_isochoric_and_the_fibers_are_not():
    """Under a pure dilatation F = l I, I1bar = 3: a and b do nothing; the fibers (full I4f = l^2) do."""
    R, lam = _frame(3), 1.05
    F = lam * np.eye(3)
    other_iso = dataclasses.replace(HO, a=5.0, b=1.0)
    np.testing.assert_allclose(first_piola(other_iso, F, R), first_piola(HO, F, R), rtol=1e-13, atol=1e-13)
    sigma = first_piola(HO, F, R) @ F.T / lam**3
    x = lam**2 - 1
    f, s = R[:, 0], R[:, 1]
    psi_f = HO.a_f * x * np.exp(HO.b_f * x * x)
    psi_s = HO.a_s * x * np.exp(HO.b_s * x * x)
    expected = (HO.K * np.log(lam**3) * np.eye(3) + 2 * psi_f * lam**2 / lam**3 * np.outer(f, f)
                + 2 * psi_s * lam**2 / lam**3 * np.outer(s, s))
    np.testing.assert_allclose(sigma, expected, atol=1e-12)


# ------------------------------------------------------------------ LV solves
LV_MESHES = sorted(p.stem for p in (ROOT / "meshes").glob("*.msh") if p.stem != "beam")
FAST = {("lv-coarse", "P1"), ("lv-coarse", "P2")}


def test_every_lv_mesh_is_listed():
    assert "lv-coarse" in LV_MESHES and "lv-medium" in LV_MESHES and len(LV_MESHES) >= 3


@pytest.mark.parametrize("mesh,element", [
    pytest.param(m, e, marks=() if (m, e) in FAST else pytest.mark.slow)
    for m in LV_MESHES for e in ("P1", "P2")])
def test_lv_solve_converges_at_2_kpa(mesh, element):
    fm = LVForwardMap(ROOT / "meshes" / f"{mesh}.msh", element=element, material="holzapfel-ogden")
    res = fm.solve({**material_inputs("holzapfel-ogden"), **DEFAULT_ANGLES})
    assert res.converged, res.reason
    assert res.solution.load_factor == 1.0
    ref = res.reference_qoi
    # the cavity inflates, the wall keeps its volume within the compressibility of K = 10 kPa
    assert 1.2 * ref["cavity_volume"] < res.qoi["cavity_volume"] < 2.0 * ref["cavity_volume"]
    assert abs(res.qoi["wall_volume"] / ref["wall_volume"] - 1.0) < 0.15


def test_p2_solve_from_the_p1_start_is_the_p2_solution_from_zero():
    """Full Newton steps overshoot from the P1 start of a Holzapfel-Ogden P2 solve; the damped attempt converges
    at full load, to the solution of P2 load stepping from zero within the Newton tolerance."""
    from lvuq.mechanics import solve

    fm = LVForwardMap(ROOT / "meshes" / "lv-coarse.msh", element="P2", material="holzapfel-ogden")
    p = {**material_inputs("holzapfel-ogden"), **DEFAULT_ANGLES}
    res = fm.solve(p)
    assert res.converged, res.reason
    assert res.solution.warm_start == "P1 damped" and res.solution.load_factors == [1.0]
    ref = solve(fm.problem(p), load_steps=4, linear_solver=fm.linear_solver)
    assert ref.converged and len(ref.load_factors) > 1
    assert np.abs(res.displacement - ref.u).max() <= 1e-8 * np.abs(ref.u).max()


@pytest.fixture(scope="module")
def coarse_maps():
    return {law: LVForwardMap(ROOT / "meshes" / "lv-coarse.msh", material=law) for law in ("guccione", "holzapfel-ogden")}


def test_sheet_angles_change_the_holzapfel_ogden_solution_not_the_guccione_one(coarse_maps):
    turned = {"beta_endo": -10.0, "beta_epi": 80.0}
    out = {}
    for law, fm in coarse_maps.items():
        p = {**material_inputs(law), **DEFAULT_ANGLES}
        a, b = fm.solve(p), fm.solve({**p, **turned})
        assert a.converged and b.converged, (a.reason, b.reason)
        out[law] = {k: b.qoi[k] / a.qoi[k] - 1.0 for k in a.qoi}
    assert max(abs(v) for v in out["guccione"].values()) < 1e-9
    assert abs(out["holzapfel-ogden"]["cavity_volume"]) > 1e-3


def test_lv_inputs_are_the_laws_parameters_and_the_angles(coarse_maps):
    fm = coarse_maps["holzapfel-ogden"]
    assert fm.inputs == HolzapfelOgden.parameter_names() + tuple(DEFAULT_ANGLES)
    p = {**material_inputs("holzapfel-ogden"), **DEFAULT_ANGLES}
    with pytest.raises(ValueError, match="missing inputs a_fs"):
        fm.problem({k: v for k, v in p.items() if k != "a_fs"})
    with pytest.raises(ValueError, match="unknown inputs C"):
        fm.problem({**p, "C": 1.0})
    with pytest.raises(ValueError, match="did you mean 'holzapfel-ogden'"):
        LVForwardMap(ROOT / "meshes" / "lv-coarse.msh", material="holzapfel")

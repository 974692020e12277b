"""Strain, stress and twist QoIs of prescribed deformations, against closed forms; the catalogue."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import SOLVE_RTOL
from lvuq.errors import InputError
from lvuq.lv.catalogue import CATALOGUE, DEFAULT_QOIS, TWIST_LEVELS, catalogue_table
from lvuq.lv.geometry import lv_shape
from lvuq.lv.model import LV_QOIS, LVForwardMap, model_a_means
from lvuq.lv.qoi import lv_qois

MESHES = Path(__file__).resolve().parents[1] / "meshes"
ALL = [n for n in CATALOGUE if n != "pv_volume"]
STRAINS = ["fiber_strain_endo", "fiber_strain_mid", "fiber_strain_epi"]
STRESSES = ["fiber_stress_endo", "fiber_stress_mid", "fiber_stress_epi"]


@pytest.fixture(scope="module", params=["P1", "P2"])
def case(request):
    fm = LVForwardMap(MESHES / "lv-coarse.msh", element=request.param, qois=ALL)
    return fm, fm.problem(model_a_means())


def evaluate(fm, problem, motion):
    """The QoIs of the displacement u = motion(X) - X at the nodes of the map's space."""
    X = fm.space.node_points
    u = (motion(X) - X).ravel()
    return fm.outputs.evaluate(problem, u)


def rotation(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_reference_configuration_has_zero_strain_stress_and_twist(case):
    fm, pb = case
    q = evaluate(fm, pb, lambda X: X)
    for k in ["gls", "gcs", "twist"]:
        assert q[k] == 0.0, k
    for k in STRAINS + STRESSES:  # the frame is orthonormal to round-off: (|f|^2 - 1) / 2 ~ 1e-17
        assert abs(q[k]) < 1e-14, k
    assert q["meridian_length"] == fm.reference_qoi["meridian_length"]


def test_rigid_motion_gives_zero_strains_and_twist(case):
    fm, pb = case
    R, t = rotation([1.0, 2.0, 3.0], 0.7), np.array([0.3, -1.0, 2.0])
    q = evaluate(fm, pb, lambda X: X @ R.T + t)
    for k in STRAINS + ["gls", "gcs"]:
        assert abs(q[k]) < 1e-13, (k, q[k])
    assert abs(q["twist"]) < 1e-10
    for k in STRESSES:  # Cauchy stress rotates with the body: zero stays zero (up to round-off in J)
        assert abs(q[k]) < 1e-12, (k, q[k])
    for k in LV_QOIS:
        assert q[k] == pytest.approx(fm.reference_qoi[k], rel=1e-12)


def test_uniform_stretch_closed_forms(case):
    """x = s X: E_ff = (s^2 - 1) / 2, GLS = GCS = s - 1, no twist; Guccione's f.sigma.f = S_ff / s with
    S_ff = C exp(W) bff e + K J ln J / s^2, e = (s^2 - 1) / 2, W = (bff + 2 bxx) e^2, J = s^3."""
    fm, pb = case
    s = 1.08
    q = evaluate(fm, pb, lambda X: s * X)
    e = 0.5 * (s * s - 1.0)
    for k in STRAINS:
        assert q[k] == pytest.approx(e, rel=1e-13)
    assert q["gls"] == pytest.approx(s - 1.0, rel=1e-12)
    assert q["gcs"] == pytest.approx(s - 1.0, rel=1e-12)
    assert abs(q["twist"]) < 1e-10
    m = pb.material
    J = s**3
    S_ff = m.C * np.exp((m.bff + 2 * m.bxx) * e * e) * m.bff * e + m.K * J * np.log(J) / s**2
    for k in STRESSES:
        assert q[k] == pytest.approx(S_ff / s, rel=1e-12)


def test_axial_stretch_fiber_strain_and_circumferential_strain(case):
    """x = (X, Y, l Z): E_ff = (l^2 - 1) / 2 f_z^2 at each point (mean over a third); GCS = 0 (the
    mid-ventricular circle lies in a short-axis plane); radial scaling (a X, a Y, Z): GCS = a - 1."""
    fm, pb = case
    lam = 1.1
    q = evaluate(fm, pb, lambda X: X * [1.0, 1.0, lam])
    fz2 = pb.frame[..., 0][..., 2] ** 2  # (m, q) reference fiber z components
    dx = fm.space.dx
    third = fm.outputs.thirds
    for k, name in enumerate(STRAINS):
        sel = third == k
        expected = 0.5 * (lam * lam - 1.0) * np.sum(dx[sel] * fz2[sel]) / np.sum(dx[sel])
        assert q[name] == pytest.approx(expected, rel=1e-12)
    assert abs(q["gcs"]) < 1e-14
    assert q["gls"] > 0
    radial = evaluate(fm, pb, lambda X: X * [0.9, 0.9, 1.0])
    assert radial["gcs"] == pytest.approx(-0.1, rel=1e-12)


def test_longitudinal_strain_of_an_axial_stretch_matches_the_smooth_mid_wall_ellipse(case):
    """The mid-wall meridian is close to that of the spheroid with the mean semi-axes: stretched by l
    along the axis its arc length grows as that ellipse's (semi-axes r, l L) does."""
    fm, pb = case
    shape = lv_shape()
    r, L, h = 0.5 * (shape.r_endo + shape.r_epi), 0.5 * (shape.l_endo + shape.l_epi), shape.h

    def arc(stretch):
        v = np.linspace(0.0, np.arccos(-h / L), 20001)
        ds = np.sqrt((r * np.cos(v)) ** 2 + (stretch * L * np.sin(v)) ** 2)
        return float(np.sum(0.5 * (ds[1:] + ds[:-1]) * np.diff(v)))

    lam = 1.1
    q = evaluate(fm, pb, lambda X: X * [1.0, 1.0, lam])
    assert q["gls"] == pytest.approx(arc(lam) / arc(1.0) - 1.0, rel=0.01)
    assert fm.reference_qoi["meridian_length"] == pytest.approx(arc(1.0), rel=0.03)


def _twist_about_axis(fm, angle_of_depth):
    """Rotate every node about the long axis by angle_of_depth(depth below the base plane) (rad, right-handed
    about the axis pointing to the base)."""
    x0, e = fm.geometry.axis(fm.mesh.points)

    def motion(X):
        d = X - x0
        depth = -(d @ e)
        out = np.empty_like(X)
        for k, (a, dk) in enumerate(zip(angle_of_depth(depth), d)):
            out[k] = x0 + rotation(e, a) @ dk
        return out

    return motion


def test_twist_of_two_rigidly_rotated_halves_is_exact(case):
    """Nodes above the mid-depth turn by a, below by b: twist = -(b - a) degrees exactly (positive
    counter-clockwise seen from the apex, i.e. about the axis pointing to the apex)."""
    fm, pb = case
    D = fm.outputs.curves.depth
    a, b = np.radians(3.0), np.radians(-7.0)
    q = evaluate(fm, pb, _twist_about_axis(fm, lambda depth: np.where(depth < 0.45 * D, a, b)))
    assert q["twist"] == pytest.approx(-np.degrees(b - a), rel=1e-10)
    assert abs(q["gcs"]) < 1e-12


def test_twist_of_a_linear_rotation_field(case):
    """Rotation kappa * depth about the base-pointing axis: twist = -kappa (0.8 - 0.1) D (in degrees),
    up to the P1 interpolation of the rotated positions."""
    fm, pb = case
    D = fm.outputs.curves.depth
    kappa = np.radians(1.5)  # per cm
    q = evaluate(fm, pb, _twist_about_axis(fm, lambda depth: kappa * depth))
    expected = -np.degrees(kappa * (TWIST_LEVELS[1] - TWIST_LEVELS[0]) * D)
    assert q["twist"] == pytest.approx(expected, rel=1e-3)


# --------------------------------------------------------------------- catalogue and selection
def test_default_selection_is_the_four_qois_computed_as_before():
    fm = LVForwardMap(MESHES / "lv-coarse.msh")
    assert fm.qoi_names == LV_QOIS == DEFAULT_QOIS
    res = fm.solve(model_a_means())
    assert list(res.qoi) == list(LV_QOIS) and all(isinstance(v, float) for v in res.qoi.values())
    state = lv_qois(fm.geometry, fm.mesh.points + fm.space.vertex_values(res.displacement))
    for k in LV_QOIS:
        assert res.qoi[k] == pytest.approx(state[k], rel=1e-12)
    assert set(res.reference_qoi) == set(LV_QOIS)
    assert res.reference_qoi == lv_qois(fm.geometry, fm.mesh.points)


def test_selected_qois_come_in_the_order_asked_and_the_four_agree_with_the_default_map():
    names = ["twist", "fiber_strain_mid", "cavity_volume", "gls"]
    fm = LVForwardMap(MESHES / "lv-coarse.msh", qois=names)
    res = fm.solve(model_a_means())
    assert list(res.qoi) == names
    default = LVForwardMap(MESHES / "lv-coarse.msh").solve(model_a_means())
    assert res.qoi["cavity_volume"] == pytest.approx(default.qoi["cavity_volume"], rel=SOLVE_RTOL)
    # filling stretches the fibers and lengthens the wall
    assert res.qoi["fiber_strain_mid"] > 0 and res.qoi["gls"] > 0


@pytest.mark.parametrize("qois, match", [(["twst"], "did you mean 'twist'"), (["gls", "gls"], "twice"),
                                         (["pv_volume"], "pv_points"), ("gls", "list")])
def test_bad_selections_are_one_line_errors(qois, match):
    with pytest.raises(InputError, match=match):
        LVForwardMap(MESHES / "lv-coarse.msh", qois=qois)


def test_catalogue_table_lists_every_qoi_with_unit_and_definition():
    rows = catalogue_table().splitlines()[2:]
    assert [r.split("|")[1].strip(" `") for r in rows] == list(CATALOGUE)
    for q in CATALOGUE.values():
        assert q.unit and q.definition and "\n" not in q.definition and "|" not in q.definition


def test_the_docs_table_is_the_catalogue():
    """docs/qois.md shows catalogue_table() between its markers (paste the new table when the catalogue changes)."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "qois.md").read_text()
    start, end = text.index("<!-- qoi-table -->\n"), text.index("<!-- /qoi-table -->")
    assert text[start + len("<!-- qoi-table -->\n"):end].strip() == catalogue_table()

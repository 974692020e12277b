"""LDRB fibers (helix and sheet angles against the exact geometry) and fiber fields."""

from __future__ import annotations

import dataclasses

import meshio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lvuq.errors import InputError
from lvuq.fem.mesh import Mesh
from lvuq.fibers import FiberField, constant_field, ldrb, read_field, with_angles, write_field_vtu
from lvuq.lv.geometry import lv_mesh, lv_shape

ANGLES = {"ENDO": (50.0, -65.0), "EPI": (-40.0, 25.0)}


@pytest.fixture(scope="module")
def mesh():
    return lv_mesh("coarse")


@pytest.fixture(scope="module")
def field(mesh):
    return ldrb(mesh, 50.0, -40.0, -65.0, 25.0)


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _exact_frame(points, surface):
    """Circumferential, meridional (to the base) and outward normal of the smooth spheroid."""
    s = lv_shape()
    r, l = (s.r_endo, s.l_endo) if surface == "ENDO" else (s.r_epi, s.l_epi)
    normal = np.column_stack([points[:, 0] / r**2, points[:, 1] / r**2, (points[:, 2] + s.h) / l**2])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    e_theta = np.cross([0.0, 0.0, 1.0], points)
    e_theta /= np.linalg.norm(e_theta, axis=1)[:, None]
    return e_theta, np.cross(normal, e_theta), normal


def _angles_vs_exact(mesh, field, surface):
    """Helix and sheet angles (deg) at the surface's vertices > 1 cm from the long axis."""
    v = np.unique(mesh.facets[surface])
    p = mesh.points[v]
    v = v[np.hypot(p[:, 0], p[:, 1]) > 1.0]
    e0, e1, e2 = _exact_frame(mesh.points[v], surface)
    f, s = field.f[v], field.s[v]
    helix = np.degrees(np.arctan2(_dot(f, e1), _dot(f, e0)))
    sheet = np.degrees(np.arctan2(-_dot(s, e2), _dot(s, np.cross(e2, f))))
    return helix, sheet


def test_frames_orthonormal_right_handed_no_nan(mesh, field):
    q = np.stack([field.f, field.s, field.n], axis=2)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", q, q), np.broadcast_to(np.eye(3), q.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(q), 1.0, atol=1e-12)
    e = np.stack([field.circumferential, field.longitudinal, field.transmural], axis=2)
    assert np.all(np.isfinite(e))
    np.testing.assert_allclose(np.linalg.det(e), 1.0, atol=1e-12)
    for g in ("ENDOPT", "EPIPT"):  # the apex, where grad psi and grad phi are parallel
        k = mesh.vertex_groups[g]
        np.testing.assert_allclose(_dot(field.longitudinal[k], field.transmural[k]), 0, atol=1e-12)


def test_coordinates_meet_their_dirichlet_values(mesh, field):
    assert np.all(field.phi[np.unique(mesh.facets["ENDO"])] == 0)
    assert np.all(field.phi[np.unique(mesh.facets["EPI"])] == 1)
    assert np.all(field.psi[np.unique(mesh.facets["BASE"])] == 1)
    assert field.psi[mesh.vertex_groups["ENDOPT"][0]] == 0 == field.psi[mesh.vertex_groups["EPIPT"][0]]
    for u in (field.phi, field.psi):  # discrete maximum principle (holds here: psi, phi in [0, 1])
        assert u.min() >= -1e-12 and u.max() <= 1 + 1e-12


def test_angles_in_the_ldrb_frame_are_the_inputs(mesh, field):
    # in the rule's own frame the helix angle is exactly alpha(phi), linear in phi
    helix = np.degrees(np.arctan2(_dot(field.f, field.longitudinal), _dot(field.f, field.circumferential)))
    np.testing.assert_allclose(helix, 50.0 * (1 - field.phi) - 40.0 * field.phi, atol=1e-9)
    a = np.cross(field.transmural, field.f)
    sheet = np.degrees(np.arctan2(-_dot(field.s, field.transmural), _dot(field.s, a)))
    np.testing.assert_allclose(sheet, -65.0 * (1 - field.phi) + 25.0 * field.phi, atol=1e-9)


@pytest.mark.parametrize("surface", ["ENDO", "EPI"])
def test_helix_and_sheet_angles_against_exact_geometry(mesh, field, surface):
    # Measured against the smooth spheroid's frame (circumferential, meridional, normal),
    # away from the apex (> 1 cm from the axis). The only error is the recovered vertex
    # gradient at boundary vertices (one-sided, first order in h ~ 0.55 cm here): measured
    # mean 0.3 deg (helix) and 1.1 deg (sheet), max 5.8 / 7.0 deg near the apex, halving
    # with each refinement.
    alpha, beta = ANGLES[surface]
    helix, sheet = _angles_vs_exact(mesh, field, surface)
    assert np.mean(np.abs(helix - alpha)) < 0.5 and np.max(np.abs(helix - alpha)) < 7.0
    assert np.mean(np.abs(sheet - beta)) < 1.5 and np.max(np.abs(sheet - beta)) < 8.0


def test_angle_errors_shrink_under_refinement(field, mesh):
    medium = lv_mesh("medium")
    fine_field = ldrb(medium)
    for surface, (alpha, beta) in ANGLES.items():
        h0, s0 = _angles_vs_exact(mesh, field, surface)
        h1, s1 = _angles_vs_exact(medium, fine_field, surface)
        assert np.mean(np.abs(h1 - alpha)) < 0.75 * np.mean(np.abs(h0 - alpha))
        assert np.mean(np.abs(s1 - beta)) < 0.75 * np.mean(np.abs(s0 - beta))


def test_helix_handedness(mesh, field):
    # z points to the base; with alpha > 0 (endo) fibers rise while turning counter-clockwise
    # seen from the base (right-handed helix), with alpha < 0 (epi) left-handed
    for surface, sign in (("ENDO", 1), ("EPI", -1)):
        v = np.unique(mesh.facets[surface])
        p = mesh.points[v]
        v = v[np.hypot(p[:, 0], p[:, 1]) > 1.0]
        e_theta = np.cross([0.0, 0.0, 1.0], mesh.points[v])
        assert np.all(sign * _dot(field.f[v], e_theta) * field.f[v, 2] > 0)


def test_beta_zero_makes_n_transmural_and_other_angles(mesh):
    f = ldrb(mesh, 60.0, -60.0, 0.0, 0.0)
    np.testing.assert_allclose(f.n, f.transmural, atol=1e-14)
    helix, _ = _angles_vs_exact(mesh, f, "EPI")
    assert np.mean(np.abs(helix + 60.0)) < 0.5


def test_rotated_mesh_rotates_the_field(mesh, field):
    rot = Rotation.from_rotvec([0.4, 0.9, -0.3])
    user = Mesh(points=rot.apply(mesh.points) + 2.0, cells=mesh.cells, facets=mesh.facets,
                vertex_groups=mesh.vertex_groups)
    turned = ldrb(user)
    off_axis = np.hypot(mesh.points[:, 0], mesh.points[:, 1]) > 1e-9  # fallback frames use fixed axes
    for name in ("f", "s", "n"):
        np.testing.assert_allclose(getattr(turned, name)[off_axis], rot.apply(getattr(field, name)[off_axis]),
                                   atol=1e-8)
    np.testing.assert_allclose(turned.phi, field.phi, atol=1e-10)


def test_constant_field_orthonormalises_and_rejects_bad_frames(mesh):
    c = constant_field(mesh, [3, 0, 0], [1, 2, 0], [0.5, 0, 1])
    assert c.f.shape == (mesh.n_vertices, 3) and c.transmural is None
    np.testing.assert_allclose(c.f[7], [1, 0, 0])
    np.testing.assert_allclose(c.s[7], [0, 1, 0])
    np.testing.assert_allclose(c.n[7], [0, 0, 1])
    with pytest.raises(InputError, match="s .after removing its f part. is zero"):
        constant_field(mesh, [1, 0, 0], [2, 0, 0], [0, 0, 1])
    with pytest.raises(InputError, match="left-handed"):
        constant_field(mesh, [1, 0, 0], [0, 1, 0], [0, 0, -1])
    with pytest.raises(InputError, match="f must have 3 components"):
        constant_field(mesh, [1, 0], [0, 1, 0], [0, 0, 1])


def test_npz_and_vtu_fields_round_trip(mesh, field, tmp_path):
    npz = tmp_path / "fib.npz"
    np.savez(npz, f=field.f, s=field.s, n=field.n, phi=field.phi)
    back = read_field(npz, mesh)
    np.testing.assert_allclose(back.f, field.f, atol=1e-14)
    np.testing.assert_array_equal(back.phi, field.phi)
    assert back.transmural is None
    vtu = tmp_path / "fib.vtu"
    write_field_vtu(mesh, field, vtu)
    back = read_field(vtu, mesh)
    for name in ("f", "s", "n", "transmural", "psi"):
        np.testing.assert_allclose(getattr(back, name), getattr(field, name), atol=1e-14)


def test_field_file_errors_name_file_and_key(mesh, field, tmp_path):
    npz = tmp_path / "nos.npz"
    np.savez(npz, f=field.f, n=field.n)
    with pytest.raises(InputError, match=r"nos\.npz: no array 's'; found: f, n"):
        read_field(npz, mesh)
    bad = tmp_path / "shape.npz"
    np.savez(bad, f=field.f[:10], s=field.s, n=field.n)
    expected = rf"shape\.npz: array 'f' has shape \(10, 3\), expected \({mesh.n_vertices}, 3\)"
    with pytest.raises(InputError, match=expected):
        read_field(bad, mesh)
    moved = tmp_path / "moved.vtu"
    meshio.write(moved, meshio.Mesh(mesh.points + 1.0, [("tetra", mesh.cells)],
                                    point_data={"f": field.f, "s": field.s, "n": field.n}))
    with pytest.raises(InputError, match=r"moved\.vtu: points differ"):
        read_field(moved, mesh)
    with pytest.raises(InputError, match=r"none\.npz: no such fiber file"):
        read_field(tmp_path / "none.npz", mesh)


def test_field_is_frozen(field):
    assert isinstance(field, FiberField)
    with pytest.raises(dataclasses.FrozenInstanceError):
        field.f = field.s


def test_amg_cg_and_direct_laplace_solves_agree(mesh, monkeypatch):
    import importlib

    ldrb_module = importlib.import_module("lvuq.fibers.ldrb")  # the module; lvuq.fibers.ldrb is the function
    direct = ldrb(mesh)
    monkeypatch.setattr(ldrb_module, "DIRECT_LIMIT", 0)  # force the pyamg-preconditioned CG path
    iterative = ldrb(mesh)
    np.testing.assert_allclose(iterative.phi, direct.phi, atol=1e-9)
    np.testing.assert_allclose(iterative.psi, direct.psi, atol=1e-9)
    np.testing.assert_allclose(iterative.f, direct.f, atol=1e-6)


def test_with_angles_equals_a_fresh_ldrb(mesh, field):
    again = with_angles(field, 60.0, -50.0, -30.0, 10.0)
    fresh = ldrb(mesh, 60.0, -50.0, -30.0, 10.0)
    for name in ("f", "s", "n"):
        np.testing.assert_allclose(getattr(again, name), getattr(fresh, name), atol=1e-12)
    with pytest.raises(InputError, match="no LDRB axes"):
        with_angles(constant_field(mesh, [1, 0, 0], [0, 1, 0], [0, 0, 1]))

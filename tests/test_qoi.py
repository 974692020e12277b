"""LV quantities of interest: exact transformations and independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lvuq.errors import InputError, MeshError
from lvuq.fem.mesh import Mesh, checked_mesh
from lvuq.fem.scalar import p1_mass
from lvuq.lv.geometry import lv_mesh
from lvuq.lv.qoi import QOI_NAMES, LVGeometry, lv_qois

VOLUMES = ("cavity_volume", "wall_volume")
LENGTHS = ("apex_lengthening", "wall_thickness")


@pytest.fixture(scope="module")
def mesh():
    return lv_mesh("coarse")


@pytest.fixture(scope="module")
def geom(mesh):
    return LVGeometry.from_mesh(mesh)


@pytest.fixture(scope="module")
def ref(geom, mesh):
    return lv_qois(geom, mesh.points)


def test_keys_and_types(ref):
    assert tuple(ref) == QOI_NAMES
    assert all(isinstance(v, float) for v in ref.values())


def test_scaling_multiplies_volumes_by_s3_and_lengths_by_s(geom, mesh, ref):
    s = 1.37
    q = lv_qois(geom, s * mesh.points)
    for k in VOLUMES:
        assert q[k] == pytest.approx(s**3 * ref[k], rel=1e-12)
    for k in LENGTHS:
        assert q[k] == pytest.approx(s * ref[k], rel=1e-12)


def test_rigid_motion_leaves_qois_unchanged(geom, mesh, ref):
    rot = Rotation.from_euler("xyz", [31.0, -47.0, 112.0], degrees=True)
    q = lv_qois(geom, rot.apply(mesh.points) + [3.0, -2.0, 7.5])
    for k in QOI_NAMES:
        assert q[k] == pytest.approx(ref[k], rel=1e-11)


def test_anisotropic_stretch(geom, mesh, ref):
    # x, y scaled by a (radial), z by c (long axis): volumes a^2 c, thickness a, apex c
    a, c = 1.1, 0.9
    q = lv_qois(geom, mesh.points * [a, a, c])
    for k in VOLUMES:
        assert q[k] == pytest.approx(a * a * c * ref[k], rel=1e-12)
    assert q["wall_thickness"] == pytest.approx(a * ref["wall_thickness"], rel=1e-12)
    assert q["apex_lengthening"] == pytest.approx(c * ref["apex_lengthening"], rel=1e-12)


def test_wall_volume_equals_mass_matrix_sum(mesh, ref):
    assert ref["wall_volume"] == pytest.approx(p1_mass(mesh.points, mesh.cells).sum(), rel=1e-12)


def test_wall_volume_is_the_sum_of_the_cells_signed_volumes_at_any_positions(geom, mesh):
    """The boundary-surface sum equals the cells' sum for distorted positions too (interior faces cancel)."""
    from lvuq.fem.mesh import signed_volumes

    h = np.ptp(mesh.points, axis=0).min()
    x = mesh.points + 0.02 * h * np.random.default_rng(1).standard_normal(mesh.points.shape)
    assert lv_qois(geom, x)["wall_volume"] == pytest.approx(signed_volumes(x, mesh.cells).sum(), rel=1e-13)
    assert geom.surface.shape[0] < mesh.n_cells


def test_cavity_volume_with_origin_inside_plus_base_cap(mesh, ref):
    # the divergence theorem with x0 = c inside the cavity needs the base cap: a cone of
    # height dist(c, base) over the ring polygon; must give the same volume
    p = mesh.points
    c = np.array([0.3, -0.2, -5.0])
    tri = p[mesh.facets["ENDO"]] - c  # wall-outward = into the cavity: minus sign
    endo = -np.einsum("ci,ci->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6
    ring = p[mesh.vertex_groups["ENDORING"]]
    order = np.argsort(np.arctan2(ring[:, 1], ring[:, 0]))
    x, y = ring[order, 0], ring[order, 1]
    cap_area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert ref["cavity_volume"] == pytest.approx(endo + cap_area * (0.0 - c[2]) / 3, rel=1e-12)
    # and the closed polyhedral cavity is smaller than the smooth one by O(h^2)
    assert 0 < 170.0 - ref["cavity_volume"] < 0.02 * 170.0


def test_lengths_of_the_idealised_shape(mesh, ref):
    p = mesh.points
    apex = p[mesh.vertex_groups["EPIPT"][0], 2] - p[mesh.vertex_groups["ENDOPT"][0], 2]
    assert ref["apex_lengthening"] == pytest.approx(-apex, rel=1e-13)
    r = lambda g: np.hypot(p[mesh.vertex_groups[g], 0], p[mesh.vertex_groups[g], 1]).mean()  # noqa: E731
    assert ref["wall_thickness"] == pytest.approx(r("EPIRING") - r("ENDORING"), rel=1e-12)


def test_user_mesh_tilted_and_reversed_facets(mesh, ref):
    # a "user" mesh: rotated, translated, facets given with the opposite orientation
    rot = Rotation.from_rotvec([0.3, -0.8, 0.2])
    user = Mesh(points=rot.apply(mesh.points) - 4.0, cells=mesh.cells,
                facets={k: v[:, ::-1] for k, v in mesh.facets.items()}, vertex_groups=mesh.vertex_groups)
    geom = LVGeometry.from_mesh(user)
    x0, e = geom.axis(user.points)
    np.testing.assert_allclose(e, rot.apply([0, 0, 1.0]), atol=1e-12)
    q = lv_qois(geom, user.points)
    for k in QOI_NAMES:
        assert q[k] == pytest.approx(ref[k], rel=1e-11)


def test_loaded_state_displacement(geom, mesh, ref):
    # radial displacement u = eps * (x, y, 0): an exact a = 1 + eps, c = 1 stretch
    eps = 0.05
    u = eps * mesh.points * [1.0, 1.0, 0.0]
    q = lv_qois(geom, mesh.points + u)
    assert q["cavity_volume"] == pytest.approx((1 + eps) ** 2 * ref["cavity_volume"], rel=1e-12)
    assert q["apex_lengthening"] == pytest.approx(ref["apex_lengthening"], rel=1e-12)


def test_positions_shape_is_checked(geom, mesh):
    with pytest.raises(InputError, match=rf"positions have shape \(10, 3\), expected \({mesh.n_vertices}, 3\)"):
        lv_qois(geom, mesh.points[:10])


def test_missing_groups_are_clear_errors(mesh):
    bare = Mesh(points=mesh.points, cells=mesh.cells, facets={"ENDO": mesh.facets["ENDO"]})
    with pytest.raises(MeshError, match="unknown vertex group 'ENDOPT'"):
        LVGeometry.from_mesh(bare)
    wrong = checked_mesh(mesh.points, mesh.cells, mesh.facets,
                         {**mesh.vertex_groups, "ENDOPT": np.array([0, 1])})
    with pytest.raises(MeshError, match="'ENDOPT' has 2 vertices; 1 expected"):
        LVGeometry.from_mesh(wrong)

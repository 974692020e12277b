"""An LV made with cardiac-geometries (gmsh): long axis x, metres, curve groups for the rings.

``cardiac_geometries_core.lv_ellipsoid`` cuts two prolate spheroids (semi-axes
r_short, r_long) at the angle mu_base; mu_base = -pi/2 puts the base plane at
x = 0 (the equator), the apex at x = -r_long. Its ENDORING / EPIRING groups
are curves (in version 1.5 the meridians, not the base rings): lvuq ignores
curve groups and derives the rings from BASE, ENDO and EPI. The analytic
reference QoIs of this shape: apex lengthening r_long_epi - r_long_endo, wall
thickness at the base r_short_epi - r_short_endo (the ring vertices lie on the
smooth surfaces), cavity volume 2/3 pi r_short_endo^2 r_long_endo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lvuq.lv.geometry import mesh_info
from lvuq.lv.model import LV_QOIS, LVForwardMap, check_lv_mesh, model_a_means

SHAPE = {"r_short_endo": 0.025, "r_short_epi": 0.035, "r_long_endo": 0.09, "r_long_epi": 0.097}  # m


@pytest.fixture(scope="module")
def cg_mesh(tmp_path_factory):
    """A coarse cardiac-geometries LV (about 600 vertices, 2,100 tets; well under a second of gmsh)."""
    import cardiac_geometries_core as cgc

    path = tmp_path_factory.mktemp("cg") / "lv_ellipsoid.msh"
    return cgc.lv_ellipsoid(path, psize_ref=0.012, mu_base_endo=-math.pi / 2, mu_base_epi=-math.pi / 2, **SHAPE)


def test_cardiac_geometries_mesh_is_read_with_derived_rings(cg_mesh):
    info = check_lv_mesh(cg_mesh, units="m")
    assert info["derived_groups"] == ["ENDORING", "EPIRING"]  # MYOCARDIUM, ENDOPT, EPIPT are in the file
    np.testing.assert_allclose(info["base_normal"], [1.0, 0.0, 0.0], atol=1e-9)
    assert info["base_offset"] < 1e-12
    q = info["reference_qoi"]  # cm, cm^3
    assert q["apex_lengthening"] == pytest.approx(100 * (SHAPE["r_long_epi"] - SHAPE["r_long_endo"]), rel=1e-9)
    assert q["wall_thickness"] == pytest.approx(100 * (SHAPE["r_short_epi"] - SHAPE["r_short_endo"]), rel=1e-9)
    exact = 2 / 3 * math.pi * (100 * SHAPE["r_short_endo"]) ** 2 * 100 * SHAPE["r_long_endo"]
    assert 0.9 * exact < q["cavity_volume"] < exact  # the inscribed polyhedron is smaller
    assert mesh_info(cg_mesh, units="m")["qoi"] == q
    # the gmsh physical tags work as well as the names
    by_tag = check_lv_mesh(cg_mesh, units="m", groups={"BASE": 5, "ENDO": 6, "EPI": 7})
    assert by_tag["reference_qoi"] == q


def test_cardiac_geometries_mesh_solves(cg_mesh):
    res = LVForwardMap(cg_mesh, units="m").solve(model_a_means())
    assert res.converged, res.reason
    ref, q = res.reference_qoi, res.qoi
    assert all(np.isfinite(q[k]) for k in LV_QOIS)
    assert q["cavity_volume"] > 1.2 * ref["cavity_volume"]  # filling
    assert q["wall_thickness"] < ref["wall_thickness"]      # the wall thins
    assert abs(q["wall_volume"] / ref["wall_volume"] - 1) < 0.2  # nearly incompressible


def test_a_base_that_is_not_flat_is_reported(tmp_path, caplog):
    """cardiac-geometries' default cut angles give endo and epi base rings at different x: a conical base."""
    import cardiac_geometries_core as cgc

    path = cgc.lv_ellipsoid(tmp_path / "cone.msh", psize_ref=0.015, **SHAPE)
    with caplog.at_level("WARNING", logger="lvuq.lv.frame"):
        info = check_lv_mesh(path, units="m")
    assert info["base_offset"] > 0.05  # cm
    assert "the BASE is not flat" in caplog.text

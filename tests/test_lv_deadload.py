"""The LV with a dead-load cavity pressure (``LVForwardMap(follower=False)``) against the follower pressure.

Theory: the follower traction -p J F^-T N dA acts on the current endocardium, the dead load -p N dA
on the reference one. They differ by p (J F^-T - I) N = O(p |grad u|) = O(p^2): for an infinitesimal
load the two solutions agree to first order, so the relative difference of the cavity-volume change
vanishes linearly in p (halving p halves it); at finite load the inflating cavity's current area is
larger than its reference area and its normals turn, and the follower load inflates more.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from lvuq.lv.model import LVForwardMap, model_a_means

ROOT = Path(__file__).resolve().parents[1]
COARSE = ROOT / "meshes" / "lv-coarse.msh"


def _dv(pressure: float, follower: bool) -> tuple[float, dict]:
    res = LVForwardMap(COARSE, pressure=pressure, follower=follower).solve(model_a_means())
    assert res.converged, res.reason
    return res.qoi["cavity_volume"] - res.reference_qoi["cavity_volume"], res.qoi


def test_dead_and_follower_loads_agree_to_first_order_for_small_pressures():
    rel = {}
    for p in (0.01, 0.02):
        dv_f, _ = _dv(p, True)
        dv_d, _ = _dv(p, False)
        assert dv_f > 0 and dv_d > 0
        rel[p] = (dv_f - dv_d) / dv_f
    assert 0 < rel[0.01] < 0.02  # agree for a small load
    assert rel[0.02] / rel[0.01] == pytest.approx(2.0, rel=0.15)  # the difference is O(p) relative, O(p^2) absolute


def test_at_end_diastolic_pressure_the_follower_load_inflates_more():
    dv_f, q_f = _dv(2.0, True)
    dv_d, q_d = _dv(2.0, False)
    assert dv_d < dv_f
    assert (dv_f - dv_d) / dv_f > 0.05  # a finite-strain effect, not round-off
    assert q_d["wall_thickness"] > q_f["wall_thickness"]  # less inflation, thicker wall

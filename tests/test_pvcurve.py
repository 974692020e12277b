"""Pressure-volume curves: load stepping that lands on the curve's pressures, and the curve itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import SOLVE_RTOL
from lvuq.errors import InputError
from lvuq.lv.model import LV_QOIS, LVForwardMap, model_a_means
from lvuq.mechanics.loadstep import StepControl, check_stops, extrapolate, load_stepping
from lvuq.mechanics.newton import NewtonHistory

MESHES = Path(__file__).resolve().parents[1] / "meshes"
N = 4


@pytest.fixture(scope="module")
def pv_map():
    return LVForwardMap(MESHES / "lv-coarse.msh", pv_points=N)


@pytest.fixture(scope="module")
def nominal(pv_map):
    res = pv_map.solve(model_a_means())
    assert res.converged, res.reason
    return res


# ----------------------------------------------------------------- load stepping
def _scalar_attempt(max_step: float, log: list):
    """Newton on u + u^3 = 10 lam from any start; refuses steps longer than ``max_step`` (a failed step)."""
    state = {"lam": 0.0}

    def attempt(u, lam):
        log.append(lam)
        if lam - state["lam"] > max_step + 1e-15:
            return None, RuntimeError("step too long")
        u = np.array(u, dtype=float)
        hist = NewtonHistory()
        for _ in range(50):
            r = u + u**3 - 10.0 * lam
            hist.residuals.append(float(abs(r[0])))
            if abs(r[0]) < 1e-14:
                break
            du = -r / (1.0 + 3.0 * u**2)
            u = u + du
            hist.increments.append(float(abs(du[0])))
        state["lam"] = lam
        return u, hist

    return attempt


def test_load_stepping_lands_on_every_stop_even_when_steps_are_cut():
    stops = (0.1, 0.35, 0.6, 0.61, 1.0)
    tried: list = []
    u, lam, record, reason = load_stepping(_scalar_attempt(0.2, tried), np.zeros(1), StepControl(load_steps=2), stops)
    assert reason == "" and lam == 1.0
    assert set(stops) <= set(record.load_factors)  # exactly, not approximately
    assert len(record.stop_states) == len(stops)
    assert len(tried) > len(record.load_factors)  # some attempts failed and their steps were cut
    for s, state in zip(stops, record.stop_states):
        assert state[0] + state[0] ** 3 == pytest.approx(10.0 * s, abs=1e-12)
    assert np.all(np.diff(record.load_factors) > 0)


def test_stops_must_be_load_factors_in_the_unit_interval():
    assert check_stops([1.0, 0.5]) == (0.5, 1.0)
    for bad in ([0.0], [1.5], [0.5, 0.5], [-0.1]):
        with pytest.raises(InputError):
            check_stops(bad)


def test_extrapolation_is_exact_for_polynomials_of_its_degree():
    lams = [0.1, 0.2, 0.4]
    states = [(t, np.array([3.0 * t * t - t + 2.0])) for t in lams]
    assert extrapolate(states, 0.7)[0] == pytest.approx(3.0 * 0.49 - 0.7 + 2.0, rel=1e-13)
    assert extrapolate(states[1:], 0.7)[0] == pytest.approx(
        states[2][1][0] + (0.7 - 0.4) / 0.2 * (states[2][1][0] - states[1][1][0]), rel=1e-15)


# ----------------------------------------------------------------- the curve
def test_curve_pressures_are_hit_exactly(pv_map, nominal):
    assert pv_map.pv_pressures.tolist() == [2.0 * k / N for k in range(1, N + 1)]
    assert nominal.pv_pressure.tolist() == pv_map.pv_pressures.tolist()
    assert set(k / N for k in range(1, N + 1)) <= set(nominal.solution.load_factors)
    assert pv_map.qoi_names == (*LV_QOIS, "pv_volume")
    assert nominal.qoi["pv_volume"].shape == (N,)
    assert nominal.pv_states.shape == (N, pv_map.n_dofs)


def test_last_point_is_the_end_pressure_cavity_volume(pv_map, nominal):
    pv = nominal.qoi["pv_volume"]
    assert pv[-1] == nominal.qoi["cavity_volume"]  # the same state
    plain = LVForwardMap(MESHES / "lv-coarse.msh").solve(model_a_means())  # another load path to the same state
    assert pv[-1] == pytest.approx(plain.qoi["cavity_volume"], rel=SOLVE_RTOL)
    for k in LV_QOIS:
        assert nominal.qoi[k] == pytest.approx(plain.qoi[k], rel=SOLVE_RTOL)


def test_curve_is_monotone_and_starts_above_the_unloaded_volume(nominal):
    pv = nominal.qoi["pv_volume"]
    assert pv[0] > nominal.reference_qoi["cavity_volume"]
    assert np.all(np.diff(pv) > 0)
    # passive myocardium stiffens: the compliance dV/dp falls along the curve
    assert np.all(np.diff(np.diff(np.concatenate([[nominal.reference_qoi["cavity_volume"]], pv]))) < 0)


def test_each_point_equals_a_solve_to_its_pressure(pv_map, nominal):
    """The states at the stops are converged (relative residual 1e-3 of their load): volumes within 1e-4
    (measured on lv-medium: 5.1e-5, benchmarks/bench_solve.py --pv --pv-check)."""
    for k in (0, 2):
        single = LVForwardMap(MESHES / "lv-coarse.msh", pressure=float(pv_map.pv_pressures[k])).solve(model_a_means())
        assert nominal.qoi["pv_volume"][k] == pytest.approx(single.qoi["cavity_volume"], rel=1e-4)


def test_warm_starts_give_the_same_curve(pv_map, nominal):
    p = dict(model_a_means(), C=1.2, bff=7.0, alpha_endo=53.0)
    cold = pv_map.solve(p)
    one_state = pv_map.solve(p, initial_guess=nominal.displacement)  # cannot give the curve: steps from zero
    path = pv_map.solve(p, initial_guess=nominal.pv_states)
    assert cold.converged and one_state.converged and path.converged
    assert one_state.solution.warm_start == "none"
    assert path.solution.warm_start == "path"
    assert path.solution.load_factors == [k / N for k in range(1, N + 1)]
    assert one_state.solution.load_factors == cold.solution.load_factors
    # every curve within the accuracy of its stops (converged to 1e-3 of their load) of solves to the full
    # tolerance at each pressure: at most 6.8e-5 in 24 repeats of each of these three on either precision of
    # the factors; how far two curves differ depends on when the linear solver refactors, which is timed
    full = [LVForwardMap(MESHES / "lv-coarse.msh", pressure=float(q)).solve(p).qoi["cavity_volume"]
            for q in pv_map.pv_pressures]
    for res in (cold, one_state, path):
        np.testing.assert_allclose(res.qoi["pv_volume"], full, rtol=1e-4)
    for res in (one_state, path):
        assert res.qoi["pv_volume"][-1] == pytest.approx(cold.qoi["pv_volume"][-1], rel=SOLVE_RTOL)


def test_p2_curve_from_the_p1_curve():
    fm = LVForwardMap(MESHES / "lv-coarse.msh", element="P2", pv_points=2)
    res = fm.solve(model_a_means())
    assert res.converged, res.reason
    assert res.solution.warm_start == "P1"
    assert res.solution.load_factors == [0.5, 1.0]
    assert res.qoi["pv_volume"][-1] == res.qoi["cavity_volume"]
    assert np.all(np.diff(res.qoi["pv_volume"]) > 0)


def test_a_failed_solve_reports_a_nan_curve(pv_map):
    res = pv_map.solve(dict(model_a_means(), C=1e-6, K=1e-6))  # far too soft: Newton cannot reach full load
    assert not res.converged and res.reason
    assert res.qoi["pv_volume"].shape == (N,) and np.isnan(res.qoi["pv_volume"]).all()
    assert res.pv_states is None


@pytest.mark.parametrize("bad", [-1, 2.5, True, "3"])
def test_pv_points_must_be_a_count(bad):
    with pytest.raises(InputError, match="pv_points"):
        LVForwardMap(MESHES / "lv-coarse.msh", pv_points=bad)

"""Where the time of ``lvuq run`` goes (phases in the run record) and the speed-ups that must not change results."""

from __future__ import annotations

import json
import logging

import pytest
from helpers import SOLVE_RTOL, run_cli, write_study

from lvuq.sweep import store as st
from lvuq.workflow.phases import Phases, process_start
from lvuq.workflow.run import run_study

DESIGN = "orders = [1, 2]\noversampling = [1, 2]\nvalidation = 4\nqmc = 6"


def test_process_start_is_before_now_and_after_boot():
    import time

    t = process_start()
    assert time.time() - 3600 * 24 * 365 < t <= time.time()


def test_process_start_is_the_start_of_the_process_to_a_clock_tick():
    """A child's own process_start lies between its spawn and its report (not whole seconds off)."""
    import subprocess
    import sys
    import time

    before = time.time()
    out = subprocess.run([sys.executable, "-c", "import time; from lvuq.workflow.phases import process_start; "
                          "print(process_start(), time.time())"], capture_output=True, text=True, check=True)
    start, now = map(float, out.stdout.split())
    assert before - 0.02 <= start <= now


def test_phases_are_recorded_in_order_in_the_run_record(tmp_path, cluster_address, caplog):
    store = tmp_path / "st.zarr"
    phases = Phases()
    phases.add("start-up", phases.origin)
    with caplog.at_level(logging.INFO, logger="lvuq.workflow.phases"):
        out = run_study(write_study(tmp_path / "a", name="p", design=DESIGN), store=store, scheduler=cluster_address,
                        phases=phases, report_dir=tmp_path / "rep")
    names = ["start-up", "checks", "prepare", "cluster", "sampling", "analysis", "report", "shutdown"]
    assert [n for n in out["phases"] if n != "warm-up"] == names  # in the order they ended
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("phase ")]
    lines = [ln for ln in lines if ln.split()[1] != "warm-up"]  # a line for each worker's, the span so far
    assert [ln.split()[1] for ln in lines] == names[1:], lines  # one line per phase, as `lvuq -v run` prints them
    rec = st.read_attrs(store, "p")["runs"][out["run"]]
    assert rec["phases"] == out["phases"] and abs(rec["process_start"] - phases.origin) < 1e-6
    ph = rec["phases"]
    assert all(ph[a]["start"] <= ph[a]["end"] for a in names)
    # the cluster starts while the study is checked and its store prepared; the other phases follow one another
    assert ph["start-up"]["end"] <= ph["checks"]["start"] + 1e-3 <= ph["cluster"]["start"] + 2e-3
    assert ph["checks"]["end"] <= ph["prepare"]["start"] + 1e-3
    assert max(ph["prepare"]["end"], ph["cluster"]["end"]) <= ph["sampling"]["start"] + 1e-3
    for a, b in zip(names[4:], names[5:]):
        assert ph[a]["end"] <= ph[b]["start"] + 1e-3
    assert ph["start-up"]["start"] == 0.0
    # the workers' warm-up (on their clocks, this machine's) began once the cluster was there
    warm = ph["warm-up"]
    assert ph["cluster"]["end"] - 1e-2 <= warm["start"] <= warm["end"] <= ph["sampling"]["end"] + 1e-2, ph
    # the samples were recorded during the sampling phase
    fin = st.read_arrays(store, "p", ["finished_at"])["finished_at"] - rec["process_start"]
    assert (fin >= ph["sampling"]["start"] - 1e-3).all() and (fin <= ph["sampling"]["end"] + 1e-3).all()


@pytest.mark.parametrize("analysis", [True, False])
def test_the_cluster_phase_of_a_cluster_of_its_own_begins_with_its_workers_fork_server(tmp_path, analysis):
    # `lvuq run` starts the fork server first thing, before the study is read: the cluster's start begins there
    study = write_study(tmp_path / "a", name="f", design=DESIGN)
    res = run_cli("-v", "run", str(study), "--store", str(tmp_path / "s.zarr"), "--workers", "1",
                  *([] if analysis else ["--no-analysis"]), timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ph = st.read_attrs(tmp_path / "s.zarr", "f")["runs"][-1]["phases"]
    assert 0.0 <= ph["cluster"]["start"] <= ph["start-up"]["end"] + 1e-3 <= ph["checks"]["start"] + 2e-3, ph
    assert ph["cluster"]["end"] <= ph["sampling"]["start"] + 1e-3, ph


def test_a_library_run_starts_its_timeline_at_the_call(tmp_path, cluster_address):
    out = run_study(write_study(tmp_path / "a", name="q", design=DESIGN), store=tmp_path / "s.zarr",
                    scheduler=cluster_address, analysis=False)
    assert "start-up" not in out["phases"] and out["phases"]["checks"]["start"] < 1.0


# ------------------------------------------------------------ analysis without chaospy / scipy.stats
SPECS = [{"name": "a", "distribution": "normal", "mean": 6.6, "std": 0.99},
         {"name": "b", "distribution": "lognormal", "mean": 10.0, "std": 1.5},
         {"name": "c", "distribution": "uniform", "lower": -3.14159, "upper": 3.14159},
         {"name": "d", "distribution": "lognormal", "mean": 1.1, "std": 0.165},
         {"name": "e", "distribution": "lognormal", "mean": 3.0, "std": 2.5}]


def test_closed_form_recurrences_equal_chaospy_stieltjes():
    import chaospy
    import numpy as np

    from lvuq.uq.distributions import make_distribution
    from lvuq.uq.pce import recurrence_coefficients

    for order in (0, 1, 2, 5, 12):
        rec = recurrence_coefficients(SPECS, order)
        for j, spec in enumerate(SPECS):
            ref = np.asarray(chaospy.stieltjes(order, make_distribution(spec))[0]).reshape(2, -1)[:, :order + 1]
            np.testing.assert_allclose(rec[:, j], ref, rtol=1e-13, atol=0)


def test_inverse_cdfs_equal_scipy_stats_bit_for_bit():
    import math

    import numpy as np
    from scipy import stats

    from lvuq.uq.distributions import lognormal_parameters, to_inputs, widen

    u = np.clip(np.random.default_rng(1).random((5000, 3)), 2.0**-53, 1 - 2.0**-53)
    u[:3] = [[2.0**-53] * 3, [1 - 2.0**-53] * 3, [0.5] * 3]
    mu, s = lognormal_parameters(10.0, 1.5)
    ref = np.column_stack([stats.norm.ppf(u[:, 0], loc=6.6, scale=0.99),
                           stats.lognorm.ppf(u[:, 1], s, scale=math.exp(mu)), -3.14159 + u[:, 2] * 2 * 3.14159])
    assert np.array_equal(to_inputs(u, SPECS[:3]), ref)
    wide = u.copy()
    wide[:, :2] = stats.norm.cdf(1.7 * stats.norm.ppf(u[:, :2]))
    assert np.array_equal(widen(u, SPECS[:3], 1.7), wide)


def test_density_and_sample_moments_equal_scipy_stats():
    import numpy as np
    from scipy import stats

    from lvuq.uq.statistics import _sample_moments, gaussian_kde

    x = np.random.default_rng(0).lognormal(size=20_000)
    grid = np.linspace(-1.0, 30.0, 128)
    ref = stats.gaussian_kde(x)(grid)
    np.testing.assert_allclose(gaussian_kde(x, grid), ref, rtol=0, atol=1e-13 * ref.max())
    skew, kurt = _sample_moments(x)
    assert abs(skew - stats.skew(x)) < 1e-12 * abs(skew) and abs(kurt - stats.kurtosis(x)) < 1e-12 * abs(kurt)


def test_halton_points_equal_scipy_bit_for_bit():
    import numpy as np
    from scipy.stats import qmc

    from lvuq.sweep.samples import halton

    for d, seed, scramble, start, stop in [(1, 0, True, 0, 10), (3, 1, False, 1, 300), (9, 12345, True, 250, 1130),
                                           (27, 7, True, 1, 60), (40, 0, False, 5000, 5050), (9, 3, False, 0, 50)]:
        def rng():
            return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))
        engine = qmc.Halton(d, scramble=scramble, rng=rng())
        if start:
            engine.fast_forward(start)
        assert np.array_equal(halton(d, start, stop, rng(), scramble), engine.random(stop - start))


# ------------------------------------------------------------------ warm-up from the kept nominal solution
def test_the_second_warm_up_solves_from_the_kept_nominal_solution(tmp_path, monkeypatch):
    from pathlib import Path

    import numpy as np

    from lvuq.models.registry import prepared_states
    from lvuq.sweep import models
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.studyfile import load_study

    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    mesh = Path(__file__).resolve().parents[1] / "meshes" / "lv-coarse.msh"
    study = tmp_path / "lv.toml"
    study.write_text(f'[study]\nname = "w"\nmodel = "lv"\n[model]\nmesh = "{mesh}"\n'
                     '[inputs.C]\ndistribution = "lognormal"\nmean = 1.1\nstd = 0.165\n'
                     '[fixed]\nK = 12.0\n[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n')
    task = models.task_spec(load_study(study), tmp_path / "s.zarr", 4)
    out, starts, qoi = [], [], []
    for _ in range(2):  # two workers, one after the other, on one machine
        models.clear_caches()
        out.append(warm_up(task))
        (state,) = prepared_states().values()
        starts.append(state.starts.fallback)
        qoi.append(models.evaluate(task, [1.2]).y)
    models.clear_caches()
    assert not out[0]["from_kept_solution"] and out[0]["newton_iterations"] > 5, out
    assert out[1]["from_kept_solution"] and out[1]["newton_iterations"] <= 1, out
    # the solution from the kept one equals the one from zero to the Newton tolerance, the QoIs to SOLVE_RTOL
    np.testing.assert_allclose(starts[1], starts[0], rtol=0, atol=1e-8 * np.abs(starts[0]).max())
    np.testing.assert_allclose(qoi[1], qoi[0], rtol=SOLVE_RTOL)
    assert out[0]["derivatives"] == "computed" and out[1]["derivatives"] == "kept"
    # damaged entries are ignored (and replaced)
    kept = sorted((tmp_path / "cache" / "solutions").glob("*.npy"))
    assert len(kept) == 2  # the nominal solution and its derivatives
    for f in kept:
        f.write_bytes(b"not an array")
    models.clear_caches()
    again = warm_up(task)
    assert not again["from_kept_solution"] and again["derivatives"] == "computed"
    models.clear_caches()
    again = warm_up(task)
    assert again["from_kept_solution"] and again["derivatives"] == "kept"
    models.clear_caches()


# ------------------------------------------------------------------ first-order warm starts, near-first order
COARSE = "meshes/lv-coarse.msh"


def test_sensitivities_equal_finite_differences_of_solutions():
    from pathlib import Path

    import numpy as np

    from lvuq.lv.model import LVForwardMap, model_a_means

    fm = LVForwardMap(Path(__file__).resolve().parents[1] / COARSE)
    p = model_a_means()
    u0 = fm.solve(p).displacement
    names = ["C", "bff", "alpha_endo"]
    S = fm.sensitivities(p, u0, names)
    for j, name in enumerate(names):
        h = 1e-3 * abs(p[name])
        up = fm.solve(dict(p, **{name: p[name] + h}), initial_guess=u0).displacement
        um = fm.solve(dict(p, **{name: p[name] - h}), initial_guess=u0).displacement
        fd = (up - um) / (2 * h)  # central difference: error O(h^2)
        assert np.linalg.norm(S[:, j] - fd) < 1e-4 * np.linalg.norm(fd), name


def test_sensitivities_along_a_fiber_field_equal_finite_differences_of_solutions():
    from pathlib import Path

    import numpy as np

    from lvuq.lv.model import LVForwardMap, model_a_means

    fm = LVForwardMap(Path(__file__).resolve().parents[1] / COARSE)
    p = model_a_means()
    u0 = fm.solve(p).displacement
    z = fm.mesh.points[:, 2] / np.abs(fm.mesh.points[:, 2]).max()
    dirs = {"eta_1": 0.3 * np.ones(fm.n_vertices), "eta_2": 0.2 * z}  # rad per unit of the coefficient
    S = fm.sensitivities(p, u0, ["C", "eta_1", "eta_2"], fiber_directions=dirs)
    C = fm.sensitivities(p, u0, ["C"])[:, 0]  # a parameter column as without fiber directions (linear solves
    assert np.linalg.norm(S[:, 0] - C) < 1e-6 * np.linalg.norm(C)  # to 1e-8, on factors possibly refreshed)
    for j, name in ((1, "eta_1"), (2, "eta_2")):
        h = 1e-3
        up = fm.solve(p, fiber_angle=h * dirs[name], initial_guess=u0).displacement
        um = fm.solve(p, fiber_angle=-h * dirs[name], initial_guess=u0).displacement
        fd = (up - um) / (2 * h)
        assert np.linalg.norm(fd) > 1e-3 * np.linalg.norm(u0), name  # the field moves the solution
        assert np.linalg.norm(S[:, j] - fd) < 1e-4 * np.linalg.norm(fd), name


def test_sensitivities_to_the_reference_shape_equal_finite_differences_of_solutions():
    import numpy as np

    from lvuq.lv.ellipsoid import EllipsoidFamily
    from lvuq.lv.model import LVForwardMap, model_a_means

    family = EllipsoidFamily("coarse")
    fm = LVForwardMap(family.mesh())
    p, g0 = model_a_means(), family.defaults()
    g0["wall_thickness_0"] = 0.72  # about a shape that is not the template's: the map moves there
    u0 = fm.solve(p, points=family.points(g0)).displacement
    names = ["C", "cavity_volume_0", "wall_thickness_0"]
    S = fm.sensitivities(p, u0, names, shape=(g0, family.points))
    C = fm.sensitivities(p, u0, ["C"])[:, 0]  # the map is back at g0: a parameter column as without shape
    assert np.linalg.norm(S[:, 0] - C) < 1e-6 * np.linalg.norm(C)
    for j, name in ((1, "cavity_volume_0"), (2, "wall_thickness_0")):
        h = 1e-3 * g0[name]
        up = fm.solve(p, initial_guess=u0, points=family.points(dict(g0, **{name: g0[name] + h}))).displacement
        um = fm.solve(p, initial_guess=u0, points=family.points(dict(g0, **{name: g0[name] - h}))).displacement
        fd = (up - um) / (2 * h)
        assert np.linalg.norm(fd) * h > 1e-4 * np.linalg.norm(u0), name  # the shape moves the solution
        assert np.linalg.norm(S[:, j] - fd) < 1e-4 * np.linalg.norm(fd), name


def test_a_shape_studys_warm_starts_predict_the_change_of_shape(tmp_path, monkeypatch):
    """The warm-up's derivatives of a geometry study include its shape inputs, about the template's shape:
    the first-order prediction of a sample of another shape is far nearer its solution than the nominal one."""
    import numpy as np

    from lvuq.lv.ellipsoid import EllipsoidFamily
    from lvuq.lv.model import model_a_means
    from lvuq.models.registry import prepared_states
    from lvuq.sweep import models
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.studyfile import load_study

    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    study = tmp_path / "c.toml"
    study.write_text('[study]\nname = "c"\nmodel = "lv"\n[model]\ngeometry = "ellipsoid"\nresolution = "coarse"\n'
                     '[inputs.C]\ndistribution = "lognormal"\nmean = 1.1\nstd = 0.165\n'
                     '[inputs.cavity_volume_0]\ndistribution = "normal"\nmean = 170.0\nstd = 17.0\n'
                     '[inputs.wall_thickness_0]\ndistribution = "normal"\nmean = 0.699\nstd = 0.07\n'
                     '[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n')
    task = models.task_spec(load_study(study), tmp_path / "s.zarr", 8)
    models.clear_caches()
    try:
        assert warm_up(task)["derivatives"] == "computed"
        (state,) = prepared_states().values()
        z0, u0, S = state.starts.origins[tuple(task["inputs"])]
        defaults = EllipsoidFamily.defaults()
        assert z0[1:].tolist() == [defaults["cavity_volume_0"], defaults["wall_thickness_0"]]
        assert np.all(np.linalg.norm(S, axis=0) > 0)  # a column for every input, the shape's too
        for z, gain in (([1.1, 187.0, 0.699], 0.25), ([1.15, 185.0, 0.74], 0.6)):  # wall thickness: less linear
            z = np.array(z)
            shape = dict(defaults, cavity_volume_0=z[1], wall_thickness_0=z[2])
            solved = state.forward_map.solve(dict(model_a_means(), C=z[0]), initial_guess=u0,
                                             points=state.geometry.points(shape))
            assert solved.converged
            without = S.copy()
            without[:, 1:] = 0.0  # no columns for the shape, as a start would predict without them
            error = np.linalg.norm(u0 + S @ (z - z0) - solved.displacement)
            assert error < gain * np.linalg.norm(u0 + without @ (z - z0) - solved.displacement), z
        models.clear_caches()  # the next worker: the ellipsoid's nominal solution and derivatives were kept
        again = warm_up(task)
        assert again["from_kept_solution"] and again["derivatives"] == "kept", again
        (state,) = prepared_states().values()
        assert np.array_equal(state.starts.origins[tuple(task["inputs"])][2], S)
    finally:
        models.clear_caches()


def test_a_shape_mode_studys_derivatives_vanish_along_a_rigid_motion_and_not_along_a_dilation(tmp_path, monkeypatch):
    """The shape modes' columns: zero for a translation of the mesh (the LV's own frame removes it), the
    dilation's equal to differences of solutions at moved vertices; kept on disk with the modes file's hash."""
    from pathlib import Path

    import numpy as np

    from lvuq.fem.mesh import read_mesh
    from lvuq.lv.model import model_a_means
    from lvuq.lv.shapepca import write_modes
    from lvuq.models.registry import prepared_states
    from lvuq.sweep import models
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.studyfile import load_study

    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    coarse = Path(__file__).resolve().parents[1] / COARSE
    mesh = read_mesh(coarse)
    n = mesh.n_vertices
    modes = np.stack([np.tile([0.0, 0.6, 0.8], (n, 1)) / np.sqrt(n), mesh.points])  # translation, dilation
    write_modes(tmp_path / "m.npz", np.zeros((n, 3)), modes, np.array([1.5, 0.05]))
    study = tmp_path / "s.toml"
    study.write_text(f'[study]\nname = "m"\nmodel = "lv"\n[model]\nmesh = "{coarse}"\n[model.shape]\n'
                     f'modes = "{tmp_path / "m.npz"}"\n'
                     '[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n')
    task = models.task_spec(load_study(study), tmp_path / "s.zarr", 6)
    assert task["inputs"] == ["shape_1", "shape_2"]
    models.clear_caches()
    try:
        assert warm_up(task)["derivatives"] == "computed"
        (state,) = prepared_states().values()
        z0, u0, S = state.starts.origins[("shape_1", "shape_2")]
        assert z0.tolist() == [0.0, 0.0]
        translation, dilation = np.linalg.norm(S, axis=0)
        assert dilation > 1e-3 * np.linalg.norm(u0) and translation < 1e-6 * dilation
        h = 1e-2
        up, um = (state.forward_map.solve(model_a_means(), initial_guess=u0,
                                          points=state.geometry.points({"shape_2": c})).displacement for c in (h, -h))
        fd = (up - um) / (2 * h)
        assert np.linalg.norm(S[:, 1] - fd) < 1e-3 * np.linalg.norm(fd)
        models.clear_caches()
        assert warm_up(task)["derivatives"] == "kept"
        write_modes(tmp_path / "m.npz", np.zeros((n, 3)), modes, np.array([1.5, 0.04]))  # other modes: computed
        models.clear_caches()
        assert warm_up(task)["derivatives"] == "computed"
    finally:
        models.clear_caches()


def test_best_start_takes_the_candidate_of_smaller_residual():
    from pathlib import Path

    import numpy as np

    from lvuq.lv.model import LVForwardMap, best_start, model_a_means

    fm = LVForwardMap(Path(__file__).resolve().parents[1] / COARSE)
    p = model_a_means()
    u = fm.solve(p).displacement
    pb = fm.problem(p)
    assert best_start(pb, [0.5 * u, u, np.full_like(u, np.nan)]) is u
    assert best_start(pb, [np.zeros(3), None]) is None


def test_the_residual_of_the_chosen_start_is_newtons_first_and_is_not_assembled_again():
    from pathlib import Path

    import numpy as np

    from lvuq.lv.model import LVForwardMap, best_start, model_a_means
    from lvuq.mechanics.solution import solve

    fm = LVForwardMap(Path(__file__).resolve().parents[1] / COARSE)
    p = model_a_means()
    u = fm.solve(p).displacement
    q = dict(p, C=1.05 * p["C"])
    runs = {}
    for keep in (True, False):
        pb = fm.problem(q)
        calls = []
        residual = pb.residual
        pb.residual = lambda *a, **k: calls.append(1) or residual(*a, **k)
        start = best_start(pb, [0.9 * u, u])
        if not keep:
            pb._kept_residual = None
        assert start is u and len(calls) == 2
        sol = solve(pb, u0=start, linear_solver="lu")  # a factorisation of every tangent: no timed choices
        runs[keep] = (len(calls), sol)
    (n_kept, kept), (n_plain, plain) = runs[True], runs[False]
    assert kept.converged and plain.converged
    assert n_kept == n_plain - 1  # Newton's first residual was best_start's
    assert kept.newton_iterations == plain.newton_iterations
    assert kept.residual_histories == plain.residual_histories  # the same numbers, bit for bit
    assert np.array_equal(kept.u, plain.u)
    pb = fm.problem(q)  # a residual kept for another point or load factor is not used
    w = pb.to_basis(pb.apply_dirichlet(u, 1.0))
    fake = (np.zeros_like(w), np.zeros_like(w))
    pb.keep_residual(w, 0.5, fake)
    assert pb.basis_residual(w, 1.0) is not fake
    pb.keep_residual(w + 1e-12, 1.0, fake)
    assert pb.basis_residual(w, 1.0) is not fake
    pb.keep_residual(w, 1.0, fake)
    assert pb.basis_residual(w, 1.0) is fake
    assert pb.basis_residual(w, 1.0) is not fake  # once


def test_near_first_is_a_permutation_that_steps_to_the_nearest():
    import numpy as np

    from lvuq.sweep.runner import near_first

    x = np.random.default_rng(3).random((200, 4)) * [1.0, 10.0, 100.0, 0.1]
    todo = np.arange(5, 200, 2)
    order = near_first(todo, x)
    assert sorted(order.tolist()) == todo.tolist()
    z = x / x[todo].std(axis=0)
    for k in range(len(order) - 1):  # each step goes to the nearest sample not yet taken
        rest = order[k + 1:]
        d = ((z[rest] - z[order[k]]) ** 2).sum(axis=1)
        assert order[k + 1] == rest[int(np.argmin(d))]


def _warm_and_cold(tmp_path, cluster_address, base: str):
    """The study file ``base`` (a ``{warm}`` slot in its [model] table) run with warm starts and without, each
    into its own store ``true.zarr`` / ``false.zarr``: yields ``(warm, run_study's summary)``."""
    for warm in ("true", "false"):
        f = tmp_path / f"{warm}.toml"
        f.write_text(base.format(warm=f"warm_start = {warm}\n"))
        yield warm, run_study(f, store=tmp_path / f"{warm}.zarr", scheduler=cluster_address, analysis=False)


def test_lv_study_with_predicted_warm_starts_equals_cold_solves(tmp_path, cluster_address):
    import numpy as np
    from pathlib import Path

    mesh = Path(__file__).resolve().parents[1] / COARSE
    base = (f'[study]\nname = "lvw"\nmodel = "lv"\n[model]\nmesh = "{mesh}"\n{{warm}}'
            '[inputs.C]\ndistribution = "lognormal"\nmean = 1.1\nstd = 0.165\n'
            '[inputs.bff]\ndistribution = "normal"\nmean = 6.6\nstd = 0.99\n'
            '[inputs.alpha_endo]\ndistribution = "normal"\nmean = 50.0\nstd = 7.5\n'
            '[design]\norders = [1]\noversampling = [3]\nvalidation = 0\nqmc = 0\n')
    y = {}
    for warm, out in _warm_and_cold(tmp_path, cluster_address, base):
        assert out["counts"]["ok"] == 12, out
        y[warm] = st.read_arrays(tmp_path / f"{warm}.zarr", "lvw", ["y", "newton_iterations"])
    np.testing.assert_allclose(y["true"]["y"], y["false"]["y"], rtol=1e-8)
    assert y["true"]["newton_iterations"].sum() < y["false"]["newton_iterations"].sum()


def test_random_field_study_with_kl_warm_starts_equals_cold_solves(tmp_path, cluster_address):
    """Model B's first-order warm starts (derivatives along the KL modes) change the Newton updates,
    not the QoIs."""
    import numpy as np
    from pathlib import Path

    mesh = Path(__file__).resolve().parents[1] / COARSE
    base = (f'[study]\nname = "lvb"\nmodel = "lv"\n[model]\nmesh = "{mesh}"\n{{warm}}'
            "[random_field]\nsigma = 0.1\nlength = 10.0\n"
            "[design]\norders = [1]\noversampling = [3]\nvalidation = 0\nqmc = 0\n")
    y = {}
    for warm, out in _warm_and_cold(tmp_path, cluster_address, base):
        assert out["counts"]["failed"] == 0 and out["counts"]["ok"] >= 9, out  # 3 (n_KL + 1), n_KL >= 2
        y[warm] = st.read_arrays(tmp_path / f"{warm}.zarr", "lvb", ["y", "newton_iterations"])
    np.testing.assert_allclose(y["true"]["y"], y["false"]["y"], rtol=1e-8)
    assert y["true"]["newton_iterations"].sum() < y["false"]["newton_iterations"].sum()


def test_split_analysis_and_its_figures_equal_the_report_drawn_here(tmp_path, cluster_address):
    """lvuq run's analysis on 2 workers (the QoIs split over them, the figures drawn there) gives the
    analysis of one task in this process and the report's figures byte for byte."""
    from lvuq.workflow.analysis import fit_study
    from lvuq.workflow.report import write_report

    (tmp_path / "three.py").write_text("import math\n\ndef f(x1, x2):\n"
                                       "    return {'a': x1 + x2 ** 2, 'b': math.sin(x2) * x1, 'c': x1 * x2,"
                                       " 'v': [x1, x1 - x2]}\n")
    study = tmp_path / "three.toml"
    study.write_text('[study]\nname = "three"\nmodel = "python"\n[model]\nfunction = "three:f"\n'
                     'qois = ["a", "b", "c", {name = "v", size = 2}]\n'
                     '[inputs.x1]\ndistribution = "normal"\nmean = 1.0\nstd = 0.3\n'
                     '[inputs.x2]\ndistribution = "uniform"\nlower = 0.0\nupper = 2.0\n'
                     "[design]\norders = [2]\noversampling = [2]\nvalidation = 4\nqmc = 8\n")
    store = tmp_path / "s.zarr"
    out = run_study(study, store=store, scheduler=cluster_address, report_dir=tmp_path / "rep")
    whole, _ = fit_study(store, "three")
    assert json.dumps(out["analysis"]) == json.dumps(whole)
    here = write_report(store, "three", tmp_path / "here", analysis=whole)  # every figure drawn in this process
    pngs = sorted(p.name for p in (tmp_path / "rep").glob("*.png"))
    assert pngs == ["a.png", "b.png", "c.png", "vector-v.png"]
    for name in pngs:
        assert (tmp_path / "rep" / name).read_bytes() == (here.parent / name).read_bytes(), name

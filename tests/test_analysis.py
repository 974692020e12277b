"""analyze_study on stores that follow docs/store.md, the CLI, and a real run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers import make_store
from lvuq.cli import main
from lvuq.errors import AnalysisError, StoreError
from lvuq.sweep.analytic import ishigami, ishigami_exact, ishigami_inputs
from lvuq.uq.analysis import analyze_data
from lvuq.workflow.analysis import analyze_study, load_study_data, load_surrogate, write_surrogates

KEYS = {"order", "n_samples", "validation_error", "loo_error", "mean", "std", "cov", "pi95",
        "skewness", "kurtosis", "qmc_std", "qmc_rel_diff", "sobol_main", "sobol_total", "candidates"}
FAILED = [3, 17, 400]  # two collocation samples, one qmc sample (samples 380.. are qmc)


@pytest.fixture(scope="module")
def ish_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("uq") / "store.zarr"
    make_store(path, "ish", ishigami_inputs(), ishigami, orders=(4, 6, 8), oversampling=(1, 2),
               validation=50, qmc=200, failed=FAILED)
    return path


@pytest.fixture(scope="module")
def ish_analysis(ish_store):
    return analyze_study(ish_store, "ish")


def test_json_format_and_accuracy(ish_analysis):
    a = ish_analysis
    assert set(a) == {"y", "_study", "_inputs"}
    e = a["y"]
    assert KEYS <= set(e)
    json.dumps(a, allow_nan=False)  # strict JSON: NaN became null
    exact = ishigami_exact()
    assert e["order"] == 8 and e["n_samples"] == 328 and e["selected_by"] == "validation_error"
    # measured on this store (order 8, 328 samples): mean 4.5e-4 and variance 1.2e-3 relative, indices 1.8e-3;
    # tolerances about twice that
    assert e["mean"] == pytest.approx(exact["mean"], rel=1e-3)
    assert e["std"] ** 2 == pytest.approx(exact["variance"], rel=2.5e-3)
    for name in ("x1", "x2", "x3"):
        assert e["sobol_main"][name] == pytest.approx(exact["main"][name], abs=4e-3)
        assert e["sobol_total"][name] == pytest.approx(exact["total"][name], abs=4e-3)
    assert e["pi95"][0] < e["mean"] < e["pi95"][1]
    assert e["cov"] == pytest.approx(e["std"] / e["mean"])
    assert e["qmc_rel_diff"] == pytest.approx((e["std"] - e["qmc_std"]) / e["qmc_std"])
    assert abs(e["qmc_rel_diff"]) < 0.05  # measured -0.026: the QMC std of 199 points, not the PCE's error


def test_failed_samples_are_masked_counted_and_reported(ish_analysis):
    info = ish_analysis["_study"]
    assert info["failed"] == 3
    assert info["counts"]["collocation"]["failed"] == 2 and info["counts"]["qmc"]["failed"] == 1
    assert info["counts"]["qmc"]["ok"] == 199 and ish_analysis["y"]["n_qmc"] == 199
    assert sum(info["failure_reasons"].values()) == 3
    chosen = [c for c in ish_analysis["y"]["candidates"] if c["chosen"]]
    assert len(chosen) == 1 and chosen[0]["n_masked"] == 2


def test_every_candidate_is_recorded_and_short_ones_skipped(ish_analysis):
    cands = ish_analysis["y"]["candidates"]
    assert [(c["order"], c["oversampling"]) for c in cands] == [
        (4, 1.0), (4, 2.0), (6, 1.0), (6, 2.0), (8, 1.0), (8, 2.0)]
    for c in cands:
        if c["oversampling"] == 1.0:  # M samples minus the 2 failed ones < M terms
            assert c["n_samples"] == c["n_terms"] - 2 and "skipped" in c["note"]
            assert c["validation_error"] is None
        else:
            assert c["validation_error"] > 0 and c["loo_error"] > 0
    fitted = [c for c in cands if c["validation_error"] is not None]
    assert min(fitted, key=lambda c: c["validation_error"])["chosen"]


def test_surrogate_round_trip_through_the_store(ish_store, ish_analysis):
    data, _, _ = load_study_data(ish_store, "ish")
    _, surrogates = analyze_data(data)
    s = surrogates["y"]
    write_surrogates(ish_store, "ish", surrogates)
    back = load_surrogate(ish_store, "ish", "y")
    x = np.random.default_rng(0).uniform(-math.pi, math.pi, (1000, 3))
    np.testing.assert_array_equal(back.evaluate(x), s.evaluate(x))
    np.testing.assert_array_equal(back.multi_indices, s.multi_indices)
    assert (back.order, back.n_samples, back.method) == (8, 328, "ols")
    assert back.errors["validation_error"] == pytest.approx(ish_analysis["y"]["validation_error"])
    with pytest.raises(StoreError, match="no surrogate for QoI 'z'"):
        load_surrogate(ish_store, "ish", "z")


def test_cli_json_and_markdown(ish_store, capsys):
    assert main(["analyze", "--store", str(ish_store), "--study", "ish", "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert KEYS <= set(doc["y"]) and "density" not in doc["y"]
    assert main(["analyze", "--store", str(ish_store), "--study", "ish", "--format", "markdown"]) == 0
    out = capsys.readouterr().out
    assert "| Quantity | mean | std (QMC) | cov | PI95 |" in out and "| x1 |" in out
    assert main(["analyze", "--store", str(ish_store), "--study", "nope"]) == 2
    assert "no study 'nope'" in capsys.readouterr().err


def test_sparse_option_records_sparse_candidates(ish_store):
    a = analyze_study(ish_store, "ish", sparse="omp", write=False)
    omp = [c for c in a["y"]["candidates"] if c["method"] == "omp"]
    assert len(omp) == 6 and all(c["terms"] <= c["n_terms"] for c in omp)
    # sparse candidates also fit with fewer samples than terms
    assert all(c["validation_error"] is not None for c in omp)
    assert a["y"]["validation_error"] <= min(c["validation_error"] for c in omp) + 1e-15


def test_lognormal_study_and_loo_selection_without_validation(tmp_path):
    inputs = [{"name": "K", "distribution": "lognormal", "mean": 10.0, "std": 1.5},
              {"name": "bff", "distribution": "normal", "mean": 6.6, "std": 0.99}]
    path = make_store(tmp_path / "s.zarr", "lin", inputs,
                      lambda x: np.column_stack([x[:, 0] + 2 * x[:, 1], x[:, 0] * x[:, 1]]),
                      qois=("sum", "prod"), orders=(1, 2), oversampling=(2,), validation=0, qmc=0,
                      pending=[4], model_name="lv")
    a = analyze_study(path, "lin")
    assert a["_study"]["not_done"] == 1 and a["prod"]["n_samples"] == 11  # 2 M(2, 2) - 1
    assert a["sum"]["selected_by"] == "loo_error"
    assert a["sum"]["mean"] == pytest.approx(10.0 + 2 * 6.6, rel=1e-10)
    assert a["sum"]["std"] == pytest.approx(math.sqrt(1.5**2 + 4 * 0.99**2), rel=1e-10)
    assert a["prod"]["order"] == 2 and a["prod"]["mean"] == pytest.approx(66.0, rel=1e-10)
    assert a["prod"]["qmc_std"] is None and a["_study"]["counts"]["validation"]["ok"] == 0


def test_too_few_samples_is_a_clear_analysis_error(tmp_path, capsys):
    path = make_store(tmp_path / "s.zarr", "few", ishigami_inputs(), ishigami, orders=(3,),
                      oversampling=(1,), validation=0, qmc=0, failed=[0])
    with pytest.raises(AnalysisError, match="too few for every candidate"):
        analyze_study(path, "few")
    assert main(["analyze", "--store", str(path), "--study", "few"]) == 2


def test_end_to_end_ishigami_study_through_the_runner(tmp_path, capsys):
    """A real study: `lvuq run` (1 local Dask worker), the runner's analysis and report,
    failures from the model's testing aid (x1 > 3.0 fails), then `lvuq analyze`."""
    study = tmp_path / "ish.toml"
    study.write_text("[study]\nname = 'ish'\nmodel = 'ishigami'\n"
                     "[model]\nfail_if = { x1 = 3.0 }\n"
                     "[design]\norders = [4, 6]\noversampling = [2]\nvalidation = 20\nqmc = 50\n")
    store = tmp_path / "s.zarr"
    code = main(["run", str(study), "--store", str(store), "--workers", "1"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "| Quantity | mean | std (QMC) | cov | PI95 |" in out
    assert (tmp_path / "report-ish" / "report.md").is_file()
    a = analyze_study(store, "ish")
    info = a["_study"]
    n_failed = sum(c["failed"] for c in info["counts"].values())
    assert n_failed == info["failed"] > 0
    assert sum(c["ok"] for c in info["counts"].values()) + n_failed == info["n_samples"] == 238
    e = a["y"]
    assert e["order"] == 6 and e["n_samples"] == 168 - e["n_masked"]
    exact = ishigami_exact()
    for name in ("x1", "x2"):  # measured 0.027 and 0.015: order 6 on 168 samples with failures masked
        assert e["sobol_total"][name] == pytest.approx(exact["total"][name], abs=0.05)
    # the stored surrogate reproduces the reported validation error on the stored samples
    s = load_surrogate(store, "ish", "y")
    data, _, _ = load_study_data(store, "ish")
    val = data.validation & data.usable
    y = data.y[val, 0]
    err = np.mean((y - s.evaluate(data.x[val])) ** 2) / np.var(y, ddof=1)
    assert err == pytest.approx(e["validation_error"], rel=1e-10)


def test_analysis_split_by_qoi_equals_the_whole(tmp_path):
    """The analysis split into tasks of every n-th QoI (as lvuq run spreads it over its workers) joins
    into exactly the analysis of one task: entries, their order, the inert inputs, the surrogates."""
    from lvuq.workflow.analysis import fit_study, merge_parts

    inputs = [{"name": "a", "distribution": "normal", "mean": 1.0, "std": 0.2},
              {"name": "b", "distribution": "uniform", "lower": 0.0, "upper": 1.0},
              {"name": "c", "distribution": "lognormal", "mean": 2.0, "std": 0.3}]

    def model(x):  # c is inert for every QoI; "v" has a component the others do not share
        return np.column_stack([x[:, 0] + x[:, 1] ** 2, np.sin(x[:, 1]) * x[:, 0], x[:, 1], 3 * x[:, 0] - x[:, 1],
                                np.exp(0.1 * x[:, 0])])

    path = make_store(tmp_path / "s.zarr", "five", inputs, model, qois=("p", "q", "v[0]", "v[1]", "r"),
                      orders=(1, 2, 3), oversampling=(2,), validation=10, qmc=20, failed=[2], pending=[5])
    whole, whole_s = fit_study(path, "five")
    assert whole["_inputs"]["inert_inputs"] == ["c"]
    for n in (2, 3, 5):
        doc, sur = merge_parts([fit_study(path, "five", part=(k, n)) for k in range(n)])
        assert json.dumps(doc) == json.dumps(whole)  # same keys in the same order, same numbers
        assert list(sur) == list(whole_s)
        for q in whole_s:
            np.testing.assert_array_equal(sur[q].coefficients, whole_s[q].coefficients)

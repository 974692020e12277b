"""Multi-fidelity studies ([correction] low_fidelity): the cheap study's surrogate plus a PCE of the discrepancy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lvuq.cli import main
from lvuq.errors import StudyFileError
from lvuq.sweep.analytic import ishigami_exact
from lvuq.uq.analysis import analyze_data
from lvuq.uq.correction import add_surrogates, low_at
from lvuq.uq.pce import Surrogate
from lvuq.uq.selection import StudyData
from lvuq.workflow.collection import collection_studies
from lvuq.workflow.studyfile import load_study

UNIFORM = [{"name": f"x{k}", "distribution": "uniform", "lower": -1.0, "upper": 1.0} for k in (1, 2, 3)]


def _data(f, n_col: int, n_val: int, seed: int, orders=(1,), oversampling=(2,)) -> StudyData:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (n_col + n_val, 3))
    return StudyData(x=x, y=f(x)[:, None], usable=np.ones(len(x), bool),
                     collocation_index=np.r_[np.arange(n_col), -np.ones(n_val, int)],
                     validation=np.r_[np.zeros(n_col, bool), np.ones(n_val, bool)], qmc=np.zeros(len(x), bool),
                     inputs=UNIFORM, qois=["y"], orders=list(orders), oversampling=list(oversampling))


def test_polynomial_discrepancy_is_recovered_exactly():
    """y_hi = y_lo + a linear function: an order-1 correction on 8 points gives y_hi's exact mean,
    variance and Sobol indices, though the cheap model (cubic, with an interaction) is never fitted here."""
    def lo(x):
        return x[:, 0] ** 3 + 2.0 * x[:, 0] * x[:, 1] + 0.5 * x[:, 2] ** 2

    def hi(x):
        return lo(x) + 0.3 + 0.8 * x[:, 1] - 0.2 * x[:, 2]

    lo_fit = analyze_data(_data(lo, 80, 20, 1, orders=(3,), oversampling=(4,)))[1]["y"]
    data = _data(hi, 8, 6, 2)
    y_lo, found = low_at(data.x, np.empty((0, 3)), np.empty((0, 1)), np.empty(0, bool), [lo_fit])
    assert not found.any()
    out, sur = analyze_data(data, low=({"y": lo_fit}, y_lo, {"low_fidelity": "lo"}))
    e = out["y"]
    # exact: x ~ U(-1, 1): E x^2 = 1/3, E x^4 = 1/5, E x^6 = 1/7
    mean = 0.3 + 0.5 / 3
    var_x1 = 1 / 7  # x1^3
    var_12 = 4.0 / 9  # 2 x1 x2 (uncorrelated with the rest)
    var_x2 = 0.64 / 3
    var_x3 = 0.25 * (1 / 5 - 1 / 9) + 0.04 / 3  # 0.5 x3^2 - 0.2 x3
    var = var_x1 + var_12 + var_x2 + var_x3
    assert e["mean"] == pytest.approx(mean, rel=1e-10)
    assert e["std"] == pytest.approx(np.sqrt(var), rel=1e-10)
    assert e["sobol_main"]["x2"] == pytest.approx(var_x2 / var, abs=1e-10)
    assert e["sobol_total"]["x1"] == pytest.approx((var_x1 + var_12) / var, abs=1e-10)
    assert e["validation_error"] < 1e-20 and e["correction"]["discrepancy_order"] == 1
    x = np.random.default_rng(3).uniform(-1, 1, (50, 3))
    np.testing.assert_allclose(sur["y"].evaluate(x), hi(x), atol=1e-10)


def test_add_surrogates_needs_the_same_inputs():
    a = Surrogate([[0, 0, 0]], [1.0], UNIFORM, 0, 1)
    other = [dict(s, upper=2.0) for s in UNIFORM]
    with pytest.raises(ValueError, match="different inputs"):
        add_surrogates(a, Surrogate([[0, 0, 0]], [1.0], other, 0, 1))


ISHIGAMI = """
[study]
name = "{name}"
model = "ishigami"
[model]
a = {a}
b = 0.1
[design]
orders = [{order}]
oversampling = [{ratio}]
validation = {val}
qmc = 0
{extra}
"""


def test_correction_collection_runs_cheap_study_first_and_corrects_it(tmp_path, capsys, cluster_address):
    """A folder with the correction study sorting first: the cheap study runs first, the correction's
    statistics and indices are those of the expensive model (exact Ishigami values), not the cheap one's."""
    folder = tmp_path / "mf"
    folder.mkdir()
    (folder / "a-hi.toml").write_text(ISHIGAMI.format(name="hi", a=7.5, order=6, ratio=2, val=20,
                                                      extra='[correction]\nlow_fidelity = "lo"'))
    (folder / "b-lo.toml").write_text(ISHIGAMI.format(name="lo", a=7.0, order=8, ratio=2, val=50, extra=""))
    assert [s.name for s in collection_studies(folder)[0]] == ["lo", "hi"]
    store = tmp_path / "s.zarr"
    assert main(["run", str(folder), "--store", str(store), "--scheduler", cluster_address]) == 0
    capsys.readouterr()
    assert main(["analyze", "--store", str(store), "--study", "hi"]) == 0
    hi = json.loads(capsys.readouterr().out)["y"]
    assert main(["analyze", "--store", str(store), "--study", "lo"]) == 0
    lo = json.loads(capsys.readouterr().out)["y"]
    exact_hi, exact_lo = ishigami_exact(7.5, 0.1), ishigami_exact(7.0, 0.1)
    assert hi["correction"]["low_fidelity"] == "lo"
    # the expensive study's 20 validation points are the cheap study's first 20: its samples, not its surrogate
    assert hi["correction"]["from_samples"] >= 20
    assert hi["mean"] == pytest.approx(exact_hi["mean"], rel=2e-3)
    assert lo["mean"] == pytest.approx(exact_lo["mean"], rel=2e-3)
    assert abs(hi["std"] ** 2 - exact_hi["variance"]) < 0.05 * abs(exact_hi["variance"] - exact_lo["variance"])
    for k in ("x1", "x2"):
        assert hi["sobol_main"][k] == pytest.approx(exact_hi["main"][k], abs=0.005)
    assert hi["validation_error"] < 1e-3


def test_a_cheap_study_with_emulators_is_corrected_through_its_best_pce(tmp_path, capsys, cluster_address):
    """The cheap study chose Gaussian-process emulators: the discrepancy PCE is added to its best PCE
    (named in the analysis), and the corrected statistics are the expensive model's."""
    folder = tmp_path / "mf"
    folder.mkdir()
    (folder / "a-hi.toml").write_text(ISHIGAMI.format(name="hi", a=7.5, order=6, ratio=2, val=20,
                                                      extra='[correction]\nlow_fidelity = "lo"'))
    (folder / "b-lo.toml").write_text(ISHIGAMI.format(name="lo", a=7.0, order=8, ratio=2, val=50,
                                                      extra='surrogates = ["gp"]'))
    store = tmp_path / "s.zarr"
    assert main(["run", str(folder), "--store", str(store), "--scheduler", cluster_address]) == 0
    capsys.readouterr()
    assert main(["analyze", "--store", str(store), "--study", "lo"]) == 0
    assert json.loads(capsys.readouterr().out)["y"]["method"] == "gp"
    assert main(["analyze", "--store", str(store), "--study", "hi"]) == 0
    hi = json.loads(capsys.readouterr().out)["y"]
    exact = ishigami_exact(7.5, 0.1)
    assert hi["correction"]["pce_instead_of_gp"] == ["y"]
    assert hi["mean"] == pytest.approx(exact["mean"], rel=2e-3)
    for k in ("x1", "x2"):
        assert hi["sobol_main"][k] == pytest.approx(exact["main"][k], abs=0.005)


def test_correction_errors_are_one_line(tmp_path, capsys, cluster_address):
    bad = tmp_path / "bad.toml"
    bad.write_text(ISHIGAMI.format(name="hi", a=7.5, order=2, ratio=2, val=5, extra='[correction]\nlow_fidelty = "lo"'))
    with pytest.raises(StudyFileError, match="correction.low_fidelty"):
        load_study(bad)
    bad.write_text(ISHIGAMI.format(name="hi", a=7.5, order=2, ratio=2, val=5,
                                   extra='[correction]\nlow_fidelity = "hi"'))
    with pytest.raises(StudyFileError, match="cannot correct itself"):
        load_study(bad)
    good = tmp_path / "hi.toml"
    good.write_text(ISHIGAMI.format(name="hi", a=7.5, order=2, ratio=2, val=5,
                                    extra='[correction]\nlow_fidelity = "lo"'))
    store = tmp_path / "s.zarr"
    assert main(["run", str(good), "--store", str(store), "--scheduler", cluster_address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "correction.low_fidelity = 'lo': no such study" in err[0] and str(good) in err[0], err
    assert not store.exists()  # refused before anything ran or was written
    assert main(["run", str(good), "--store", str(store), "--scheduler", cluster_address, "--no-analysis"]) == 0

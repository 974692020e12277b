"""The Markdown tables, the report with figures, and `lvuq report`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import make_store
from lvuq.cli import main
from lvuq.sweep.analytic import ishigami, ishigami_inputs
from lvuq.workflow.report import format_selection, format_tables, write_report


def _two_qois(x):
    return np.column_stack([ishigami(x), np.cos(x[:, 0]) + 0.2 * x[:, 1]])


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "store.zarr"
    return make_store(path, "ish", ishigami_inputs(), _two_qois, qois=("y", "wall volume"),
                      orders=(3, 5), oversampling=(2,), validation=20, qmc=50, failed=[5])


def test_write_report_has_both_tables_and_figures(store, tmp_path):
    path = write_report(store, "ish", tmp_path / "rep")
    text = path.read_text()
    assert path.name == "report.md"
    assert "| Quantity | mean | std (QMC) | cov | PI95 |" in text
    assert "| Input | y | wall volume |" in text and "| x3 |" in text
    assert "| Quantity | skewness | kurtosis (excess) |" in text
    assert "## Model selection" in text and "| **y** |" in text
    assert "1 failed samples were masked" in text
    pngs = sorted((tmp_path / "rep").glob("*.png"))
    assert [p.name for p in pngs] == ["wall_volume.png", "y.png"]
    for p in pngs:
        assert p.stat().st_size > 5000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({p.name})" in text
    doc = json.loads((tmp_path / "rep" / "analysis.json").read_text())
    assert set(doc) == {"y", "wall volume", "_study", "_inputs"}


def test_format_tables_shows_pce_and_qmc_std():
    a = {"q": {"mean": 2.0, "std": 0.5, "qmc_std": 0.49, "cov": 0.25, "pi95": [1.1, 3.0],
               "sobol_main": {"a": 0.7, "b": 0.2}, "sobol_total": {"a": 0.8, "b": 0.3}},
         "_study": {"name": "s"}}
    lines = format_tables(a).splitlines()
    assert lines[2] == "| q | 2 | 0.5 (0.49) | 0.25 | [1.1, 3] |"
    assert "| a | 0.700 / 0.800 |" in lines and "| b | 0.200 / 0.300 |" in lines
    a["q"]["qmc_std"] = None  # no QMC samples
    assert "| 0.5 (-) |" in format_tables(a)


def test_selection_table_marks_the_chosen_candidate():
    a = {"q": {"candidates": [
        {"order": 1, "oversampling": 2.0, "n_terms": 4, "terms": 4, "n_samples": 8, "n_masked": 0,
         "method": "ols", "validation_error": 0.1, "loo_error": 0.2, "chosen": False},
        {"order": 2, "oversampling": 2.0, "n_terms": 10, "terms": 10, "n_samples": 19, "n_masked": 1,
         "method": "ols", "validation_error": 0.01, "loo_error": 0.02, "chosen": True}]}}
    rows = format_selection(a).splitlines()
    assert rows[3].startswith("| **q** | 2 | 2 | 10 / 10 | 19 (1) | ols | 1.000e-02 |")


def test_report_cli(store, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["report", "--store", str(store), "--study", "ish", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out / "report.md")
    assert (out / "y.png").stat().st_size > 0

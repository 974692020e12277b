"""lvuq findings: the document regenerated from a store, on studies with known answers.

The store is written independently of lvuq.sweep (tests/helpers.make_store, same nested Halton
design as lvuq's) under the names that the shipped scan files give their studies, with QoIs that
are simple functions of the Model A inputs chosen so that the verdicts are known.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import make_store
from lvuq.cli import main
from lvuq.lv.model import MODEL_A
from lvuq.workflow.findings import shared_points, verdict

ROOT = Path(__file__).resolve().parents[1]
INPUTS = [{"name": k, "distribution": d, "mean": m, "std": s} for k, (d, m, s, _) in MODEL_A.items()]
QOIS = ("cavity_volume", "apex_lengthening", "wall_thickness", "wall_volume")
BASE = np.array([420.0, 0.98, 0.479, 137.0])


def _model(scale: float, rough: float = 0.0):
    """Linear in the standardised bff, bxx (exact for the PCE); ``rough`` adds a term an order-2 PCE cannot fit
    (so the surrogate has a known, nonzero error)."""
    def f(x):
        z, w = (x[:, 0] - 6.6) / 0.99, (x[:, 1] - 4.0) / 0.6  # bff, bxx (normal)
        return scale * BASE[None, :] * (1.0 - 0.05 * z + 0.01 * w + rough * np.sin(3.0 * z))[:, None]
    return f


def _copy_scan(src: Path, dest: Path) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(src.read_text().replace("../../meshes/", f"{ROOT / 'meshes'}/"))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("findings")
    wf = tmp / "workflows"
    _copy_scan(ROOT / "workflows" / "scans" / "loading.toml", wf / "scans" / "loading.toml")
    _copy_scan(ROOT / "workflows" / "discretisation" / "p1.toml", wf / "discretisation" / "p1.toml")
    store = tmp / "store.zarr"
    design = dict(orders=(1, 2), oversampling=(1.5,), validation=20, qmc=50)
    make_store(store, "load-pressure-2-follower-true", INPUTS, _model(1.0), qois=QOIS, model_name="lv", **design)
    make_store(store, "load-pressure-2-follower-false", INPUTS, _model(385.0 / 420.0), qois=QOIS, model_name="lv",
               **design)
    make_store(store, "load-pressure-0.5-follower-true", INPUTS, _model(0.7), qois=QOIS, model_name="lv", **design)
    p1 = dict(orders=(1, 2), oversampling=(1.5,), validation=10, qmc=20)
    make_store(store, "disc-p1-mesh-lv-medium", INPUTS, _model(1.0), qois=QOIS, model_name="lv", **p1)
    make_store(store, "disc-p1-mesh-lv-coarse", INPUTS, _model(0.99), qois=QOIS, model_name="lv", **p1)
    return tmp, wf, store


def test_shared_points_pair_the_same_inputs(setup):
    _, _, store = setup
    a, b = shared_points(store, "disc-p1-mesh-lv-coarse", "load-pressure-2-follower-true")
    assert a.shape == b.shape == (83, 4)  # the nested collocation sequences share their first 83 points
    np.testing.assert_allclose(a, 0.99 * b, rtol=1e-12)


def test_verdicts():
    assert verdict(381.0, 420.0, {"dead load": 385.0}) == "explained by dead load"
    assert verdict(381.0, 420.0, {"p = 0.5 kPa": 294.0}) == "not explained"  # overshoots far beyond the original
    assert verdict(381.0, 385.0, {}) == "agrees (within 2%)"
    assert verdict(381.0, None, {}) == "not measured"


def test_findings_document_from_the_store(setup, capsys):
    tmp, wf, store = setup
    out = tmp / "docs" / "findings.md"
    assert main(["findings", "--store", str(store), "--workflows", str(wf), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    text = out.read_text()
    mean = 420.0  # the model is linear in standardised inputs: the PCE mean is exact
    assert f"| Model A cavity volume mean (cm^3) | 381 | 385.6 | {mean:.4g} |" in text
    row = next(line for line in text.splitlines() if line.startswith("| Model A cavity volume mean"))
    assert row.endswith("| explained by dead load |") and "dead load: 385" in row and "K = 100 kPa: not measured" in row
    assert "- dead load: explains Model A cavity volume mean (cm^3)" in text
    # discretisation: lv-coarse is 1% below lv-medium at every shared point, in mean and in std
    disc = next(line for line in text.splitlines() if line.startswith("| lv-coarse P1 (2 layers)"))
    assert disc.startswith("| lv-coarse P1 (2 layers) | 83 | -1.00% | -1.00% |")
    assert "| lv-fine P1 (20,000 vertices, 3 layers) | not measured |" in text
    assert "| Model B sigma 0.5: cavity volume std (cm^3) | 3 | 18 | 4.67 | not measured" in text
    assert "Scan `load`" not in text and (out.parent / "findings" / "load-cavity_volume.png").stat().st_size > 1000
    assert "PCE std inside the QMC std's 95% confidence interval:" in text


def test_findings_without_a_store_exits_2(tmp_path, capsys):
    assert main(["findings", "--store", str(tmp_path / "none.zarr"), "--out", str(tmp_path / "f.md")]) == 2
    assert "no such store" in capsys.readouterr().err


def test_discretisation_error_of_the_candidates_against_the_finest(tmp_path):
    """lv-medium P2 equal to the reference passes every statistic; lv-medium P1 2% low fails the mean and std."""
    wf, store = tmp_path / "workflows", tmp_path / "store.zarr"
    for f in ("p1.toml", "p2.toml", "p2-refine.toml", "refine.toml", "p2-correction.toml"):
        _copy_scan(ROOT / "workflows" / "discretisation" / f, wf / "discretisation" / f)
    p1 = dict(orders=(1, 2), oversampling=(1.5,), validation=10, qmc=20, qois=QOIS, model_name="lv")
    make_store(store, "disc-p2ref-mesh-lv-medium-l4", INPUTS, _model(1.0, rough=4e-4), **p1)
    make_store(store, "disc-p2-mesh-lv-medium", INPUTS, _model(1.0, rough=4e-4), **p1)
    make_store(store, "disc-p1-mesh-lv-medium", INPUTS, _model(0.98, rough=4e-4), **p1)
    # P1 corrected to the reference by 20 + 10 samples of it (its 2% difference is linear: order 1 fits it)
    make_store(store, "disc-p2corr-mesh-lv-medium-l4", INPUTS, _model(1.0, rough=4e-4), orders=(1,), oversampling=(2,),
               validation=10, qmc=0, qois=QOIS, model_name="lv", correction={"low_fidelity": "disc-p1-mesh-lv-medium"})
    out = tmp_path / "findings.md"
    assert main(["findings", "--store", str(store), "--workflows", str(wf), "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    p2 = [line for line in lines if any(line.startswith(f"| lv-medium P2 | {q} |") for q in QOIS)]
    p1 = [line for line in lines if any(line.startswith(f"| lv-medium P1 (2 layers, the paper's default) | {q} |")
                                        for q in QOIS)]
    assert len(p2) == len(p1) == 4  # one row per QoI
    for line in p2:  # no discretisation difference at all
        assert "| +0.00% |" in line and line.endswith("| yes / yes / yes |")
    for line in p1:  # 2% low everywhere: the mean and the std move by -2%, the indices not at all
        assert "| -2.00% |" in line and "| -2.0% |" in line and line.endswith("| no / no / yes |")
    verdict = next(line for line in lines if line.startswith("Verdict against lv-medium-l4 P2 (4 layers): "))
    assert ("lv-medium P1 (2 layers, the paper's default): below its surrogate's error for mean 0 of 4, std 0 of 4, "
            "indices 4 of 4 QoIs; lv-medium P2: below its surrogate's error for mean 4 of 4, std 4 of 4, indices 4 of "
            "4 QoIs; lv-medium P1 + correction to lv-medium-l4 P2 (order 1, 15 + 10 P2 solves): below its "
            "surrogate's error for mean 4 of 4, std 4 of 4, indices 4 of 4 QoIs. lv-medium P1 alone, the paper's P1 "
            "default, is not justified by this "
            "criterion (its largest miss: "
            ) in verdict
    assert (" mean -2.0% against a surrogate error of 0.055%; main indices beyond the surrogate's error: none; stds: "
            "cavity_volume, apex_lengthening, wall_thickness, wall_volume). lv-medium P2 is: its discretisation error "
            "is below") in verdict
    corrected = [line for line in lines if line.startswith("| lv-medium P1 + correction to lv-medium-l4 P2")]
    assert len(corrected) == 4 and all(line.endswith("| yes / yes / yes |") for line in corrected), corrected
    assert ("lv-medium P1 + correction to lv-medium-l4 P2 (order 1, 15 + 10 P2 solves) is on the reference's own "
            "discretisation, so this row measures the correction alone") in verdict
    assert "This is the paper workflow's default for Model A: workflows/paper/model-a-p2.toml" in verdict
    geometry = next(line for line in lines if line.startswith("The element order does not change the surfaces"))
    assert "cavity_volume -0.22%" in geometry and "wall_volume -0.21%" in geometry

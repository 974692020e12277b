"""Calibration of an LV study against synthetic data from one FE solve at a known parameter point: the
apex lengthening, the wall thickness and the pressure-volume curve (``pv_points``) of that solve."""

from __future__ import annotations

from pathlib import Path

import pytest

from lvuq.lv.model import LVForwardMap, model_a_means
from lvuq.workflow.calibrate import run_calibration
from lvuq.workflow.run import run_study

COARSE = Path(__file__).resolve().parents[1] / "meshes" / "lv-coarse.msh"
TRUTH = {"C": 1.25, "bff": 5.9, "K": 10.5}
OBSERVED = ("apex_lengthening", "wall_thickness")
PV_POINTS = 4


@pytest.mark.slow
def test_true_parameters_inside_the_posterior_and_the_model_check_covers_the_data(tmp_path, cluster_address):
    params = dict(model_a_means(), **TRUTH)
    res = LVForwardMap(str(COARSE), element="P1", pressure=2.0, base_spring=1.0, pv_points=PV_POINTS).solve(params)
    assert res.converged
    study = tmp_path / "lv.toml"
    study.write_text(f'''[study]
name = "lv3"
model = "lv"

[model]
mesh = "{COARSE}"
pressure = 2.0
pv_points = {PV_POINTS}

[inputs.C]
distribution = "lognormal"
mean = 1.1
std = 0.165

[inputs.bff]
distribution = "normal"
mean = 6.6
std = 0.99

[inputs.K]
distribution = "lognormal"
mean = 10.0
std = 1.5

[design]
orders = [2, 3]
oversampling = [2]
validation = 20
qmc = 0
''')
    store = tmp_path / "s.zarr"
    out = run_study(study, store=store, scheduler=cluster_address, report_dir=tmp_path / "rep")
    assert out["counts"]["ok"] == 60
    data = "\n".join(f"{q} = {{value = {res.qoi[q]!r}, std = {0.005 * abs(res.qoi[q])!r}}}" for q in OBSERVED)
    pv = [float(v) for v in res.qoi["pv_volume"]]  # the pressure-volume curve, a vector QoI
    data += f"\npv_volume = {{value = {pv!r}, std = {[0.005 * v for v in pv]!r}}}"
    cal = tmp_path / "cal.toml"
    cal.write_text(f'[calibration]\nname = "synthetic"\nstudy = "lv3"\nstore = "s.zarr"\n\n[data]\n{data}\n\n'
                   '[sampler]\nseed = 4\n\n[check]\nsamples = 12\n')
    doc = run_calibration(cal, report_dir=tmp_path / "cal", scheduler=cluster_address)
    assert doc["status"] == "converged"
    identified = [n for n, e in doc["posterior"].items() if e["std_ratio"] < 0.5]
    assert identified, doc["posterior"]
    for name in identified:
        e = doc["posterior"][name]
        assert e["q025"] < TRUTH[name] < e["q975"], (name, e)
    assert doc["coverage"] == 1.0
    assert [o["qoi"] for o in doc["observations"]][-PV_POINTS:] == [f"pv_volume[{k}]" for k in range(PV_POINTS)]
    assert doc["pv_pressures_kpa"] == pytest.approx([0.5, 1.0, 1.5, 2.0])
    assert (tmp_path / "cal" / "pv_curve.png").is_file()
    chk = doc["check"]
    assert chk["n_ok"] == 12 and chk["coverage"] == 1.0, chk
    for o in chk["observations"]:  # the surrogate is as good at the posterior as on its validation samples
        assert o["surrogate_rms"] < 5 * o["validation_rms"] + 1e-3 * abs(o["value"])

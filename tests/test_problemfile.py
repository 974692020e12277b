"""`lvuq solve PROBLEM.toml`: validation, summary, VTU, benchmark problem."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from lvuq.cli import main

ROOT = Path(__file__).resolve().parents[1]
BEAM = ROOT / "meshes" / "beam.msh"
LV = ROOT / "meshes" / "lv-coarse.msh"

GOOD = f"""
mesh = "{BEAM}"
element = "P2"
[material]
C = 2.0
K = 100.0
bff = 8.0
bxx = 2.0
bfx = 4.0
[fibers]
constant = {{ f = [1, 0, 0], s = [0, 1, 0], n = [0, 0, 1] }}
[[dirichlet]]
boundary = "LEFT"
components = [0, 1, 2]
[[pressure]]
boundary = "BOTTOM"
value = 0.004
[solver]
load_steps = 2
[output]
probes = [[10.0, 0.5, 1.0], [0.0, 0.5, 0.5]]
"""


def _run(tmp_path: Path, text: str, capsys) -> tuple[int, str, str]:
    path = tmp_path / "problem.toml"
    path.write_text(text)
    code = main(["solve", str(path)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("old, new, needle", [
    ('element = "P2"', 'element = "P3"', "'element' = 'P3'"),
    ("K = 100.0", "K = -100.0", "'material.K' must be > 0, got -100.0"),
    ("bfx = 4.0", "bfx = 4.0\nbfz = 1.0", "unknown key 'material.bfz'"),
    ("components = [0, 1, 2]", "components = [0, 3]", "'dirichlet[0].components' = [0, 3]"),
    (f'mesh = "{BEAM}"', 'mesh = "no/such/mesh.msh"', "'mesh': file not found: 'no/such/mesh.msh'"),
    ('boundary = "BOTTOM"', 'boundary = "BOTOM"', "unknown facet group 'BOTOM' (did you mean 'BOTTOM'?)"),
    ("load_steps = 2", "load_stepz = 2", "unknown key 'solver.load_stepz' (did you mean 'solver.load_steps'?)"),
    ("value = 0.004", "value = 'high'", "'pressure[0].value' must be a number, got 'high'"),
    ("probes = [[10.0, 0.5, 1.0], [0.0, 0.5, 0.5]]", "probes = [[10.0, 0.5]]", "'output.probes'"),
])
def test_bad_problem_file_exit_2_one_line(tmp_path, capsys, old, new, needle):
    assert old in GOOD
    code, out, err = _run(tmp_path, GOOD.replace(old, new), capsys)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle.replace("did you mean 'solver.load_steps'", "did you mean 'load_steps'") in lines[0] or needle in lines[0]
    assert "problem.toml" in lines[0] or "BOTOM" in lines[0]


def test_negative_robin_stiffness_is_refused(tmp_path, capsys):
    text = GOOD + '[[robin]]\nboundary = "RIGHT"\nstiffness = -1.0\n'
    code, _, err = _run(tmp_path, text, capsys)
    assert code == 2 and "'robin[0].stiffness' must be >= 0, got -1.0" in err


def test_summary_probes_and_vtu(tmp_path, capsys):
    text = GOOD.replace('[output]', '[output]\nvtu = "out/beam.vtu"')
    code, out, err = _run(tmp_path, text, capsys)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["converged"] is True and summary["reason"] == ""
    tip, clamped = summary["probes"]
    # the clamped point does not move; the tip bends upwards (pressure on the bottom face),
    # by about the published 4.17 of Land et al. (2015), problem 1
    assert np.allclose(clamped, [0.0, 0.5, 0.5], atol=1e-12)
    assert 3.9 < tip[2] < 4.3
    assert len(summary["newton_iterations"]) == len(summary["load_factors"]) >= 1
    assert summary["wall_time"] > 0
    assert "qoi" not in summary  # not an LV mesh
    vtu = meshio.read(tmp_path / "out" / "beam.vtu")
    for key in ("u", "f", "s", "n"):
        assert vtu.point_data[key].shape == (vtu.points.shape[0], 3)
    assert np.all(vtu.cell_data["J"][0] > 0)
    assert vtu.cell_data["cauchy_stress"][0].shape[1] == 9
    # the probe at the tip equals the interpolated VTU displacement at that vertex
    i = np.argmin(np.linalg.norm(vtu.points - [10.0, 0.5, 1.0], axis=1))
    assert np.allclose(vtu.points[i] + vtu.point_data["u"][i], tip, atol=1e-10)


def test_non_convergence_is_reported_not_raised(tmp_path, capsys):
    text = GOOD.replace("value = 0.004", "value = 40000.0").replace("load_steps = 2", "load_steps = 1\nmax_iterations = 3")
    code, out, err = _run(tmp_path, text, capsys)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["converged"] is False
    assert summary["reason"]


def test_lv_problem_reports_qois(tmp_path, capsys):
    text = f"""
mesh = "{LV}"
[material]
C = 1.1
K = 10.0
bff = 6.6
bxx = 4.0
bfx = 2.6
[fibers]
ldrb = {{ alpha_endo = 50, alpha_epi = -40, beta_endo = -65, beta_epi = 25 }}
[[dirichlet]]
boundary = "BASE"
components = [2]
[[pressure]]
boundary = "ENDO"
value = 2.0
[[robin]]
boundary = "BASE"
stiffness = 1.0
[solver]
load_steps = 4
"""
    code, out, err = _run(tmp_path, text, capsys)
    assert code == 0, err
    s = json.loads(out)
    assert s["converged"]
    assert set(s["qoi"]) == {"cavity_volume", "apex_lengthening", "wall_thickness", "wall_volume"}
    assert s["qoi"]["cavity_volume"] > 1.5 * s["reference_qoi"]["cavity_volume"]
    # the same through the Python API of the forward map
    from lvuq.lv.model import LVForwardMap, model_a_means

    res = LVForwardMap(LV).solve(model_a_means())
    for k, v in res.qoi.items():
        assert v == pytest.approx(s["qoi"][k], rel=1e-6)

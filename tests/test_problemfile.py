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


@pytest.mark.parametrize("old, new, needles", [
    ('element = "P2"', 'element = "P3"', ("element", "'P3'")),
    ("K = 100.0", "K = -100.0", ("material.K", "-100.0", "> 0")),
    ("bfx = 4.0", "bfx = 4.0\nbfz = 1.0", ("material.bfz", "unknown key")),
    ("components = [0, 1, 2]", "components = [0, 3]", ("dirichlet[0].components", "[0, 3]")),
    (f'mesh = "{BEAM}"', 'mesh = "no/such/mesh.msh"', ("mesh", "no/such/mesh.msh", "not found")),
    ('boundary = "BOTTOM"', 'boundary = "BOTOM"', ("unknown facet group 'BOTOM'", "did you mean 'BOTTOM'? facet groups in the mesh:")),
    ("load_steps = 2", "load_stepz = 2", ("solver.load_stepz", "unknown key", "did you mean")),
    ("value = 0.004", "value = 'high'", ("pressure[0].value", "'high'", "number")),
    ("probes = [[10.0, 0.5, 1.0], [0.0, 0.5, 0.5]]", "probes = [[10.0, 0.5]]", ("output.probes",)),
    ('element = "P2"', 'element = "P2"\nunits = "inch"', ("units = 'inch'", "allowed: cm, mm, m")),
    ('element = "P2"', 'element = "P2"\n[groups]\nENDOO = "x"', ("groups.ENDOO", "did you mean 'ENDO'")),
    ('element = "P2"', 'element = "P2"\n[groups]\nENDO = 1.5', ("groups.ENDO = 1.5", "gmsh physical tag")),
    ('element = "P2"', 'element = "P2"\n[groups]\nENDO = "inner"', ("no facet group 'inner'", "beam.msh")),
])
def test_bad_problem_file_exit_2_one_line(tmp_path, capsys, old, new, needles):
    assert old in GOOD
    code, out, err = _run(tmp_path, GOOD.replace(old, new), capsys)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert "problem.toml" in lines[0] or "BOTOM" in lines[0]


def test_negative_robin_stiffness_is_refused(tmp_path, capsys):
    text = GOOD + '[[robin]]\nboundary = "RIGHT"\nstiffness = -1.0\n'
    code, _, err = _run(tmp_path, text, capsys)
    assert code == 2 and "robin[0].stiffness" in err and "-1.0" in err and ">= 0" in err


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


LV_ANY_FRAME = """
mesh = "{mesh}"
units = "{units}"
[material]
C = 1.1
K = 10.0
bff = 6.6
bxx = 4.0
bfx = 2.6
[fibers]
ldrb = {{ alpha_endo = 50, alpha_epi = -40, beta_endo = -65, beta_epi = 25 }}
[[pressure]]
boundary = "{endo}"
value = 2.0
[[robin]]
boundary = "BASE"
stiffness = 1.0
[[dirichlet]]
boundary = "BASE"
normal = true
[groups]
ENDO = "{endo}"
[solver]
load_steps = 4
[output]
probes = [[{probe}]]
"""


def test_rotated_mm_copy_of_an_lv_problem_gives_the_same_qois(tmp_path, capsys):
    """The LV problem in a problem file (base clamp along its normal): the copy is the same problem.

    The copy is rotated, translated, in mm and calls ENDO "inner"; QoIs stay cm / cm^3,
    the probe is given and reported in mm. Both equal the LV forward map's.
    """
    from scipy.spatial.transform import Rotation

    from lvuq.fem.mesh import Mesh, read_mesh, write_mesh

    mesh = read_mesh(LV)
    R, shift = Rotation.from_rotvec([0.4, -1.3, 2.0]).as_matrix(), np.array([30.0, -12.0, 5.0])
    facets = {"BASE": mesh.facets["BASE"], "inner": mesh.facets["ENDO"], "EPI": mesh.facets["EPI"]}
    write_mesh(Mesh(10.0 * mesh.points @ R.T + shift, mesh.cells, facets), tmp_path / "copy.msh")
    apex = mesh.points[mesh.vertex_groups["EPIPT"][0]]
    runs = []
    for name, units, endo, probe in (("orig", "cm", "ENDO", apex), ("copy", "mm", "inner", 10.0 * R @ apex + shift)):
        folder = tmp_path / name
        folder.mkdir()
        text = LV_ANY_FRAME.format(mesh=LV if name == "orig" else tmp_path / "copy.msh", units=units, endo=endo,
                               probe=", ".join(map(repr, map(float, probe))))
        code, out, err = _run(folder, text, capsys)
        assert code == 0, err
        runs.append(json.loads(out))
    orig, copy = runs
    assert orig["converged"] and copy["converged"] and copy["units"] == "mm"
    for k in orig["qoi"]:
        assert copy["reference_qoi"][k] == pytest.approx(orig["reference_qoi"][k], rel=1e-12)
        assert copy["qoi"][k] == pytest.approx(orig["qoi"][k], rel=1e-8), k
    np.testing.assert_allclose(copy["probes"][0], 10.0 * R @ np.array(orig["probes"][0]) + shift, atol=1e-6)
    from lvuq.lv.model import LVForwardMap, model_a_means

    res = LVForwardMap(LV).solve(model_a_means())
    for k, v in res.qoi.items():
        assert v == pytest.approx(copy["qoi"][k], rel=1e-6)

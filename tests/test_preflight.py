"""Up-front checks of `lvuq run` and a study on a user's own (cardiac-geometries) mesh.

A study that cannot run exits 2 with one line naming the file and what is
wrong, before it takes the study's lease (so before a store or a cluster
exists); a collection checks every study first.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import SOLVE_RTOL, stop_env, write_study
from lvuq.cli import main
from lvuq.sweep import store as st

ROOT = Path(__file__).resolve().parents[1]
DESIGN = "orders = [1]\noversampling = [1]\nvalidation = 2\nqmc = 2"
INPUTS = ('[inputs.C]\ndistribution = "lognormal"\nmean = 1.1\nstd = 0.165\n'
          '[inputs.bff]\ndistribution = "normal"\nmean = 6.6\nstd = 0.99')


def _lv_study(folder: Path, mesh: Path | str, name: str = "own", opts: str = "") -> Path:
    return write_study(folder, name=name, model="lv", model_opts=f'mesh = "{mesh}"\n{opts}', extra=INPUTS,
                       design=DESIGN)


@pytest.fixture
def not_a_mesh(tmp_path):
    p = tmp_path / "scan.msh"
    p.write_text("this is a patient scan report, not a gmsh file\n")
    return p


@pytest.mark.parametrize("case", ["missing", "not_a_mesh", "no_lv_groups"])
def test_unrunnable_study_exits_2_at_once_and_writes_nothing(tmp_path, not_a_mesh, case):
    mesh = {"missing": tmp_path / "nowhere.msh", "not_a_mesh": not_a_mesh,
            "no_lv_groups": ROOT / "meshes" / "beam.msh"}[case]
    p = _lv_study(tmp_path / "s", mesh)
    store = tmp_path / "store.zarr"
    # a driver that got as far as taking the study's lease - before any cluster or write - would die
    # there (SIGKILL, lvuq.stophook): exit 2 shows it stopped before, not a cluster failing every sample
    env = stop_env(tmp_path / "stops", "lease.commit")
    res = subprocess.run([sys.executable, "-m", "lvuq.cli", "run", str(p), "--store", str(store)], env=env,
                         capture_output=True, text=True, timeout=300)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith("lvuq: error:") and mesh.name in lines[0], res.stderr
    assert "Traceback" not in res.stderr and "dashboard" not in res.stderr
    assert not store.exists() and not (p.parent / "lvuq-store.zarr").exists()


def test_collection_checks_every_study_first(tmp_path, not_a_mesh, capsys):
    folder = tmp_path / "coll"
    _lv_study(folder, ROOT / "meshes" / "lv-coarse.msh", name="a-good")
    _lv_study(folder, not_a_mesh, name="b-bad")
    store = tmp_path / "coll.zarr"
    assert main(["run", str(folder), "--store", str(store)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and not_a_mesh.name in err[0]
    assert not store.exists()  # the good study was not started either


def test_study_on_a_cardiac_geometries_mesh(tmp_path, cluster_address, capsys):
    """cardiac-geometries' LV (long axis x, metres, rings not in the file) runs a study as it is."""
    import cardiac_geometries_core as cgc

    mesh = cgc.lv_ellipsoid(tmp_path / "lv.msh", psize_ref=0.012, mu_base_endo=-math.pi / 2,
                            mu_base_epi=-math.pi / 2, r_short_endo=0.025, r_short_epi=0.035,
                            r_long_endo=0.09, r_long_epi=0.097)
    p = _lv_study(tmp_path / "s", mesh, name="cg", opts='units = "m"\npressure = 1.0')
    store = tmp_path / "cg.zarr"
    assert main(["run", str(p), "--store", str(store), "--scheduler", cluster_address]) == 0, \
        capsys.readouterr().err
    out = capsys.readouterr().out
    assert "cavity_volume" in out and "report:" in out
    a = st.read_arrays(store, "cg", ["status", "y"])
    assert np.all(a["status"] == st.OK) and np.all(np.isfinite(a["y"]))
    cav = a["y"][:, 0]
    assert np.all((cav > 100) & (cav < 1000))  # cm^3: a 25 x 90 mm cavity filled at 1 kPa


def test_random_field_of_a_mm_mesh_is_the_cm_field(tmp_path, capsys):
    """The KL basis is computed on the mesh in cm: an mm copy has the same modes (the length is cm)."""
    import meshio

    from lvuq.workflow.run import _with_kl
    from lvuq.workflow.studyfile import load_study

    src = ROOT / "meshes" / "lv-coarse.msh"
    m = meshio.read(src)
    m.points = m.points * 10.0
    mm = tmp_path / "lv-mm.msh"
    meshio.write(mm, m, file_format="gmsh22", binary=False)
    rf = "[random_field]\nsigma = 0.1\nlength = 10.0"
    cm_study = write_study(tmp_path / "cm", name="cm", model="lv", model_opts=f'mesh = "{src}"', extra=rf,
                           design=DESIGN)
    mm_study = write_study(tmp_path / "mm", name="mm", model="lv", model_opts=f'mesh = "{mm}"\nunits = "mm"',
                           extra=rf, design=DESIGN)
    (a, basis_cm), (b, basis_mm) = (_with_kl(load_study(p), tmp_path / "none.zarr") for p in (cm_study, mm_study))
    assert a.random_field["n_kl"] == b.random_field["n_kl"] >= 1
    np.testing.assert_allclose(basis_mm.eigenvalues[:5], basis_cm.eigenvalues[:5], rtol=1e-6)
    # and `lvuq mesh info --units mm` reports the same reference QoIs (cm, cm^3) as the cm file
    assert main(["mesh", "info", str(mm), "--units", "mm"]) == 0
    q_mm = json.loads(capsys.readouterr().out)["qoi"]
    assert main(["mesh", "info", str(src)]) == 0
    q_cm = json.loads(capsys.readouterr().out)["qoi"]
    assert q_mm == pytest.approx(q_cm, rel=SOLVE_RTOL)


def test_passed_model_check_is_remembered_by_content_not_a_failure(tmp_path, monkeypatch, not_a_mesh):
    """A mesh that built once is not rebuilt for the next study (disk cache keyed by the mesh's bytes and the
    options); a changed mesh is checked again, and a failure is never remembered."""
    import shutil

    from lvuq.errors import InputError
    from lvuq.lv import model
    from lvuq.sweep.models import preflight

    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    mesh = tmp_path / "lv.msh"
    shutil.copy(ROOT / "meshes" / "lv-coarse.msh", mesh)
    opts = {"mesh": str(mesh), "element": "P1", "pressure": 2.0, "base_spring": 1.0}
    preflight({"model": "lv", "options": opts})
    assert len(list((tmp_path / "cache" / "preflight").iterdir())) == 1
    builds = []

    def counting(*a, **k):
        builds.append(a)
        raise RuntimeError("not built")

    monkeypatch.setattr(model, "LVForwardMap", counting)
    preflight({"model": "lv", "options": opts})  # remembered: not built
    assert builds == []
    with pytest.raises(InputError):  # other options: built (and here refused)
        preflight({"model": "lv", "options": dict(opts, element="P2")})
    with open(mesh, "a") as f:
        f.write("\n")  # other bytes: built again
    with pytest.raises(InputError, match="cannot build the LV model"):
        preflight({"model": "lv", "options": opts})
    assert len(builds) == 2
    monkeypatch.undo()
    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.raises(InputError):
        preflight({"model": "lv", "options": dict(opts, mesh=str(not_a_mesh))})
    assert len(list((tmp_path / "cache" / "preflight").iterdir())) == 1  # only the first build passed

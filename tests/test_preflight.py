"""Up-front checks of `lvuq run` and a study on a user's own (cardiac-geometries) mesh.

A study that cannot run exits 2 within seconds with one line naming the file
and what is wrong, before a store or a cluster exists; a collection checks
every study first.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import run_cli, write_study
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
    t0 = time.monotonic()
    res = run_cli("run", str(p), "--store", str(store), timeout=120)
    elapsed = time.monotonic() - t0
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith("lvuq: error:") and mesh.name in lines[0], res.stderr
    assert "Traceback" not in res.stderr and "dashboard" not in res.stderr
    assert not store.exists() and not (p.parent / "lvuq-store.zarr").exists()
    assert elapsed < 60  # seconds, not a cluster failing every sample (generous: shared machine)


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

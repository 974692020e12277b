"""The conventions of the ``lvuq`` command: version, help, -v/-q, the default store, choices,
``lvuq init`` templates and ``lvuq store delete``."""

from __future__ import annotations

import io
import json
import os
import socket
import tomllib
from pathlib import Path

import numpy as np
import pytest

import lvuq
from lvuq import cli
from lvuq.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]

ISHIGAMI = """[study]
name = "{name}"
model = "ishigami"
[design]
orders = [1]
oversampling = [1]
validation = 2
qmc = 3
"""


def test_version_prints_the_package_version(capsys):
    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out == f"lvuq {lvuq.__version__}\n"
    assert lvuq.__version__ == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def test_help_describes_the_tool_and_lists_the_exit_codes(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: lvuq")
    assert "uncertainty quantification of left-ventricle" in out
    for code, meaning in cli.EXIT_CODES.items():
        assert f"  {code:<4} {meaning}" in out
    assert "LVUQ_STORE" in out
    assert "argument parsing" not in out and "handler" not in out


@pytest.mark.parametrize("argv, verbose, quiet", [
    (["status"], 0, 0), (["-v", "status"], 1, 0), (["status", "-v"], 1, 0), (["status", "-vv"], 2, 0),
    (["status", "-q"], 0, 1), (["-q", "query"], 0, 1), (["mesh", "info", "m.msh", "-v"], 1, 0),
    (["store", "delete", "--study", "x", "-q"], 0, 1), (["cluster", "job-script", "--cluster-config", "c", "-v"], 1, 0),
])
def test_verbosity_options_before_or_after_the_command(argv, verbose, quiet):
    args = build_parser().parse_args(argv)
    assert (args.verbose, args.quiet) == (verbose, quiet)


def test_choices_are_the_library_names():
    from lvuq.lv.geometry import RESOLUTIONS
    from lvuq.sweep.samples import ROLES
    from lvuq.sweep.store import STATUS
    from lvuq.workflow.templates import TEMPLATES

    assert cli.RESOLUTIONS == tuple(RESOLUTIONS)
    assert cli.ROLES == tuple(ROLES)
    assert cli.STATUSES == tuple(STATUS)
    assert set(cli.INIT_KINDS) == set(TEMPLATES)


@pytest.mark.parametrize("argv", [
    ["mesh", "generate"],                                   # --out is required
    ["mesh", "generate", "--out", "x", "--resolution", "huge"],
    ["query", "--role", "training"],
    ["query", "--status", "done"],
    ["run", "s.toml", "--cluster", "pbs"],
    ["init", "model-c"],
])
def test_bad_options_exit_2(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert "error" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_report_dir_is_a_hidden_alias_of_out(capsys):
    parser = build_parser()
    assert parser.parse_args(["run", "s.toml", "--report-dir", "r"]).out == "r"
    assert parser.parse_args(["run", "s.toml", "--out", "r"]).out == "r"
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--help"])
    assert "--report-dir" not in capsys.readouterr().out


@pytest.mark.parametrize("kind", cli.INIT_KINDS)
def test_init_writes_a_study_that_a_dry_run_accepts(kind, tmp_path, monkeypatch, capsys):
    from lvuq.workflow.studyfile import load_study

    monkeypatch.chdir(tmp_path)
    assert main(["init", kind]) == 0
    written = capsys.readouterr().out.split()
    path = tmp_path / f"{kind}.toml"
    assert Path(written[0]).resolve() == path
    study = load_study(path)
    assert study.name == kind and study.n_samples > 0
    if study.model == "lv":
        assert (tmp_path / "lv-coarse.msh").read_bytes() == (ROOT / "meshes" / "lv-coarse.msh").read_bytes()
    assert main(["run", str(path), "--dry-run"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == study.n_samples if study.random_field is None else len(rows) > 0
    assert not (tmp_path / "lvuq-store.zarr").exists()  # a dry run writes nothing
    assert main(["init", kind]) == 2  # an existing file is kept
    assert "exists" in capsys.readouterr().err
    assert main(["init", kind, "--out", "sub/again.toml"]) == 0
    assert load_study(tmp_path / "sub" / "again.toml").name == kind


def _two_studies(tmp_path: Path, cluster_address: str) -> Path:
    for name in ("a", "b"):
        (tmp_path / f"{name}.toml").write_text(ISHIGAMI.format(name=name))
        assert main(["run", str(tmp_path / f"{name}.toml"), "--scheduler", cluster_address, "--no-analysis",
                     "-q"]) == 0
    return tmp_path / "lvuq-store.zarr"


def test_default_store_and_delete_one_study(tmp_path, monkeypatch, capsys, cluster_address):
    import xarray as xr

    from lvuq.sweep.query import records
    from lvuq.sweep.store import list_studies, read_arrays

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("LVUQ_STORE", raising=False)
    store = _two_studies(tmp_path, cluster_address)  # no --store: ./lvuq-store.zarr
    assert list_studies(store) == ["a", "b"]
    before = read_arrays(store, "b", ["x", "y", "status"])
    capsys.readouterr()

    assert main(["status", "--format", "json"]) == 0
    out = capsys.readouterr()
    assert set(json.loads(out.out)) == {"a", "b"} and "lvuq: store lvuq-store.zarr" in out.err

    monkeypatch.setattr("sys.stdin", io.StringIO("n\n"))  # asked, and refused: nothing happens
    assert main(["store", "delete", "--study", "a"]) == 1
    assert "delete study 'a' (9 samples)" in capsys.readouterr().err
    assert list_studies(store) == ["a", "b"]

    monkeypatch.setattr("sys.stdin", io.StringIO("y\n"))
    assert main(["store", "delete", "--study", "a"]) == 0
    assert json.loads(capsys.readouterr().out)["study"] == "a"
    assert list_studies(store) == ["b"] and not (store / "a").exists()
    after = read_arrays(store, "b", ["x", "y", "status"])
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    assert len(records(store, "b")) == 9
    assert xr.open_zarr(store, group="b").y.shape == (9, 1)
    assert main(["query", "--study", "a"]) == 2  # gone, and the message names what is left
    assert "studies in this store: b" in capsys.readouterr().err
    assert main(["query"]) == 0  # the store's only study
    assert len(capsys.readouterr().out.strip().splitlines()) == 10


def test_env_store_and_a_live_driver_refuses_delete(tmp_path, monkeypatch, capsys, cluster_address):
    from lvuq.sweep.store import list_studies

    monkeypatch.chdir(tmp_path)
    store = _two_studies(tmp_path, cluster_address)
    elsewhere = tmp_path / "other"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setenv("LVUQ_STORE", str(store))
    lease = store / "b" / "lease.json"
    lease.write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "heartbeat": 0.0}))
    assert main(["store", "delete", "--study", "b", "--yes"]) == 2
    err = capsys.readouterr().err
    assert "(LVUQ_STORE)" in err and f"is being run by pid {os.getpid()}" in err
    assert list_studies(store) == ["a", "b"]
    lease.write_text(json.dumps({"host": socket.gethostname(), "pid": 2 ** 22 + 12345, "heartbeat": 0.0}))
    assert main(["store", "delete", "--study", "b", "--yes"]) == 0  # its holder is gone
    assert list_studies(store) == ["a"]
    assert not any(elsewhere.iterdir())

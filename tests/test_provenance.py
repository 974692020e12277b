"""Per-sample provenance (issue 14): which run recorded each sample, on which host and worker, when."""

from __future__ import annotations

import csv
import io
import json
import socket

import numpy as np
from helpers import ishigami_y, make_store, write_study

import lvuq
from lvuq.cli import main
from lvuq.sweep import store as st
from lvuq.sweep.query import load_results
from lvuq.workflow.run import run_study

DESIGN = "orders = [1, 2]\noversampling = [1, 2]\nvalidation = 4\nqmc = {qmc}"  # 20 + 4 + qmc samples


def test_provenance_columns_and_runs(tmp_path, cluster_address, capsys):
    from distributed import Client

    store = tmp_path / "st.zarr"
    first = run_study(write_study(tmp_path / "a", name="p", design=DESIGN.format(qmc=6)), store=store,
                      scheduler=cluster_address, analysis=False)
    second = run_study(write_study(tmp_path / "b", name="p", design=DESIGN.format(qmc=10)), store=store,
                       scheduler=cluster_address, analysis=False)
    assert first["run"] == 0 and second["run"] == 1 and second["submitted"] == 4
    runs = st.read_attrs(store, "p")["runs"]
    assert [r["index"] for r in runs] == [0, 1] and runs[0]["id"] != runs[1]["id"]
    assert all(r["host"] == socket.gethostname() and r["lvuq_version"] == lvuq.__version__ for r in runs)
    assert [r["submitted"] for r in runs] == [30, 4] and [r["ok"] for r in runs] == [30, 4]
    assert all(r["started"] < r["ended"] for r in runs) and runs[0]["ended"] <= runs[1]["started"]
    assert runs[0]["cluster"]["scheduler"] == cluster_address
    with Client(cluster_address) as c:
        workers = set(c.scheduler_info(n_workers=-1)["workers"])
    df = load_results(store, "p")
    assert list(df.columns[-6:]) == ["run_id", "lvuq_version", "host", "worker", "started_at", "finished_at"]
    assert (df["run_id"][:30] == runs[0]["id"]).all() and (df["run_id"][30:] == runs[1]["id"]).all()
    assert (df["lvuq_version"] == lvuq.__version__).all() and (df["host"] == socket.gethostname()).all()
    assert set(df["worker"]) <= workers
    for k, r in enumerate(runs):
        rows = df[df["run_id"] == r["id"]]
        assert (rows["started_at"] >= r["started"]).all() and (rows["finished_at"] <= r["ended"]).all()
        assert (rows["started_at"] <= rows["finished_at"]).all()
    np.testing.assert_allclose(df["y"], ishigami_y(df[["x1", "x2", "x3"]].to_numpy()), rtol=1e-14, atol=1e-14)
    # the CLI: query columns, status JSON with the runs and how many samples each recorded, text lines
    assert main(["query", "--store", str(store), "--study", "p", "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert rows[0]["run_id"] == runs[0]["id"] and rows[-1]["run_id"] == runs[1]["id"]
    assert float(rows[0]["started_at"]) == df["started_at"][0] and rows[0]["worker"] in workers
    assert main(["status", "--store", str(store), "--format", "json"]) == 0
    status = json.loads(capsys.readouterr().out)["p"]
    assert [r["recorded"] for r in status["runs"]] == [30, 4] and status["layout"] == "compacted"
    assert main(["status", "--store", str(store)]) == 0
    text = capsys.readouterr().out
    assert f"run 0 {runs[0]['id']}" in text and f"run 1 {runs[1]['id']}" in text and "4 recorded now" in text


def test_format_1_store_queries_without_provenance(tmp_path, capsys):
    inputs = [{"name": f"x{k}", "distribution": "uniform", "lower": -np.pi, "upper": np.pi} for k in (1, 2, 3)]
    store = make_store(tmp_path / "f1.zarr", "old", inputs, ishigami_y, orders=(1,), validation=2, qmc=3)
    df = load_results(store, "old")
    assert (df["run_id"] == "").all() and (df["worker"] == "").all() and df["started_at"].isna().all()
    assert main(["status", "--store", str(store), "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)["old"]
    assert out["runs"] == [] and out["format"] == 1 and out["counts"]["ok"] == len(df)


def test_a_format_1_study_is_upgraded_by_a_run(tmp_path, cluster_address):
    """A study as lvuq wrote it before issue 14 (one chunk per sample, no provenance), compacted, then extended."""
    import shutil

    import zarr

    from lvuq.sweep.compact import compact_study

    store = tmp_path / "st.zarr"
    design = DESIGN.format(qmc=6) + "\nbatch = 1"
    run_study(write_study(tmp_path / "a", name="old", design=design), store=store, scheduler=cluster_address,
              analysis=False)
    g = zarr.open_group(store=zarr.storage.LocalStore(store), path="old", mode="r+", use_consolidated=False)
    for name in ("run", "worker"):
        shutil.rmtree(store / "old" / name)
    attrs = dict(g.attrs)
    for k in ("block", "runs", "layout"):
        attrs.pop(k)
    g.attrs.put(dict(attrs, lvuq_format=1))
    before = st.read_arrays(store, "old")
    compact_study(store, "old")
    out = run_study(write_study(tmp_path / "b", name="old", design=DESIGN.format(qmc=9)), store=store,
                    scheduler=cluster_address, analysis=False)
    assert out["submitted"] == 3 and out["counts"]["ok"] == 33
    attrs = st.read_attrs(store, "old")
    assert attrs["lvuq_format"] == 2 and attrs["block"] == 1 and len(attrs["runs"]) == 1
    after = st.read_arrays(store, "old", ["x", "y", "finished_at", "run", "worker"])
    for k in ("x", "y", "finished_at"):
        np.testing.assert_array_equal(after[k][:30], before[k])
    assert np.all(after["run"][:30] == -1) and np.all(after["run"][30:] == 0)
    assert all(str(w).startswith("tcp://") for w in after["worker"][30:])

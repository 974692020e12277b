"""Compaction (issue 14): shards instead of per-sample chunk files, crash-safe, read like the live layout."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from helpers import cli_env, ishigami_y, make_store, run_cli, write_study

from lvuq.errors import StoreError
from lvuq.sweep import store as st
from lvuq.sweep.compact import SCRATCH, compact_study, count_files, expand_study, is_compacted
from lvuq.sweep.query import load_results
from lvuq.workflow.run import run_study

ALL = ("x", "y", "role", "role_index", "status", "error", "wall_time", "newton_iterations", "attempts",
       "run", "worker", "finished_at", "sample")


def _same(a: dict, b: dict) -> None:
    for k in ALL:
        assert np.array_equal(np.asarray(a[k]).astype(object), np.asarray(b[k]).astype(object)) if \
            np.asarray(a[k]).dtype.kind in "OUT" else np.array_equal(a[k], b[k], equal_nan=True), k


def _xarray_y(store, study):
    import xarray as xr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a store left mid-compaction opens without consolidated metadata
        return xr.open_zarr(store, group=study, chunks=None)["y"].values


@pytest.fixture(scope="module")
def finished(tmp_path_factory, cluster_address):
    """A finished study of 150 samples in blocks of one (one chunk file per sample and array), failures included."""
    tmp = tmp_path_factory.mktemp("compact")
    p = write_study(tmp, name="c", design="orders = [4]\noversampling = [2]\nvalidation = 16\nqmc = 64\nbatch = 1",
                    model_opts="fail_if = { x1 = 2.9 }")
    store = tmp / "st.zarr"
    out = run_study(p, store=store, scheduler=cluster_address, analysis=False)
    assert out["counts"]["ok"] + out["counts"]["failed"] == 150 and out["compaction"]["layout"] == "compacted"
    return p, store


def test_compaction_merges_chunks_and_reads_the_same(finished):
    _, store = finished
    assert is_compacted(store, "c")
    compacted = st.read_arrays(store, "c", ALL)
    y_compacted = _xarray_y(store, "c")
    n_compacted = count_files(store / "c")
    expand_study(store, "c")
    assert not is_compacted(store, "c")
    live = st.read_arrays(store, "c", ALL)
    n_live = count_files(store / "c")
    _same(live, compacted)
    np.testing.assert_array_equal(_xarray_y(store, "c"), y_compacted)
    assert n_live > 150 * 7 and n_compacted < 60, (n_live, n_compacted)
    out = json.loads(run_cli("compact", "--store", str(store), "--study", "c").stdout)["c"]
    assert out["files_before"] == n_live and out["files_after"] == n_compacted and len(out["arrays"]) == len(ALL)
    _same(st.read_arrays(store, "c", ALL), live)
    ok = live["status"] == st.OK
    np.testing.assert_allclose(live["y"][ok, 0], ishigami_y(live["x"][ok]), rtol=1e-14, atol=1e-14)
    again = json.loads(run_cli("compact", "--store", str(store)).stdout)["c"]  # idempotent
    assert again["arrays"] == [] and again["files_after"] == n_compacted


def test_compaction_sigkilled_at_random_moments(finished):
    _, store = finished
    expand_study(store, "c")
    ref = st.read_arrays(store, "c", ALL)
    ref_rows = load_results(store, "c")
    rng = np.random.default_rng(14)
    cmd = [sys.executable, "-m", "lvuq.cli", "compact", "--store", str(store), "--study", "c"]
    kinds = set()
    for _ in range(5):
        proc = subprocess.Popen(cmd, env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        while not (store / "c" / SCRATCH).exists() and proc.poll() is None and time.monotonic() - t0 < 60:
            time.sleep(0.002)
        time.sleep(float(rng.uniform(0.0, 0.3)))
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        kinds.add((store / "c" / SCRATCH).exists())
        # whatever the moment: every array reads as before, through lvuq and through xarray
        _same(st.read_arrays(store, "c", ALL), ref)
        assert load_results(store, "c").equals(ref_rows)
        np.testing.assert_array_equal(_xarray_y(store, "c"), ref["y"])
        if not is_compacted(store, "c") or (store / "c" / SCRATCH).exists():
            continue
        expand_study(store, "c")  # it finished: start again from the live layout
    assert True in kinds  # at least one kill landed mid-compaction
    res = run_cli("compact", "--store", str(store), "--study", "c")  # a rerun finishes the work
    assert res.returncode == 0, res.stderr
    assert is_compacted(store, "c") and not (store / "c" / SCRATCH).exists()
    _same(st.read_arrays(store, "c", ALL), ref)
    # no stray file: every array directory holds only its zarr.json and its shards
    for name in ALL:
        entries = {e.name for e in (store / "c" / name).iterdir()}
        assert "c" not in entries and all(e == "zarr.json" or e.replace(".", "").isdigit() for e in entries), name


def test_a_compacted_study_is_extended_and_run(finished, tmp_path, cluster_address):
    _, store = finished
    compact_study(store, "c")
    before = st.read_arrays(store, "c", ALL)
    more = write_study(tmp_path, name="c", design="orders = [4]\noversampling = [2]\nvalidation = 16\nqmc = 94",
                       model_opts="fail_if = { x1 = 2.9 }")
    out = run_study(more, store=store, scheduler=cluster_address, analysis=False)
    assert out["submitted"] == 30 and out["compaction"]["layout"] == "compacted"
    after = st.read_arrays(store, "c", ALL)
    _same({k: v[:150] for k, v in after.items() if k in ALL}, before)  # old rows never recomputed
    assert np.all(after["status"][150:] != st.PENDING) and np.all(after["run"][150:] == 1)


def test_compaction_refused_while_samples_run_and_format_1_compacts(tmp_path):
    inputs = [{"name": f"x{k}", "distribution": "uniform", "lower": -np.pi, "upper": np.pi} for k in (1, 2, 3)]
    store = make_store(tmp_path / "f1.zarr", "old", inputs, ishigami_y, orders=(1, 2), validation=5, qmc=10,
                       pending=[3])
    ref = st.read_arrays(store, "old")
    st.open_study(store, "old", "r+")["status"][3] = st.RUNNING
    with pytest.raises(StoreError, match="1 samples are recorded as running"):
        compact_study(store, "old")
    st.open_study(store, "old", "r+")["status"][3] = st.PENDING
    out = compact_study(store, "old")
    assert out["files_after"] < out["files_before"]
    got = st.read_arrays(store, "old", ["x", "y", "status", "role", "role_index", "run"])
    for k in ("x", "y", "status", "role", "role_index"):
        assert np.array_equal(got[k], ref[k], equal_nan=True), k
    assert np.all(got["run"] == -1)  # format 1 recorded no provenance

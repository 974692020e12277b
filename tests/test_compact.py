"""Compaction (issue 14): shards instead of per-sample chunk files, crash-safe, read like the live layout."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest
from helpers import (call_counts, cli_env, ishigami_y, kill_group, leftovers, make_store, run_cli, stop_env,
                     wait_reached, write_study)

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


#: where the successive `lvuq compact` runs are SIGKILLed (each switches the arrays still to switch, of 13):
#: before the first switch; between the renames and the switch of the 3rd array (2 switched); after the
#: next switch (3); after 6 more (9); after the last of the remaining 4, before its clean-up
KILLS = ("compact.scratch#1", "compact.renamed#3", "compact.switched#1", "compact.switched#6", "compact.switched#4")


def test_compaction_sigkilled_at_every_step(finished, tmp_path):
    _, store = finished
    expand_study(store, "c")
    ref = st.read_arrays(store, "c", ALL)
    ref_rows = load_results(store, "c")
    cmd = [sys.executable, "-m", "lvuq.cli", "compact", "--store", str(store), "--study", "c"]
    kinds = set()
    for k, point in enumerate(KILLS):
        res = subprocess.run(cmd, env=stop_env(tmp_path / f"stops{k}", point), capture_output=True, timeout=120)
        assert res.returncode == -9, (point, res.stderr)
        kinds.add((store / "c" / SCRATCH).exists())
        # whatever the moment: every array reads as before, through lvuq and through xarray
        _same(st.read_arrays(store, "c", ALL), ref)
        assert load_results(store, "c").equals(ref_rows)
        np.testing.assert_array_equal(_xarray_y(store, "c"), ref["y"])
        if not is_compacted(store, "c") or (store / "c" / SCRATCH).exists():
            continue
        expand_study(store, "c")  # it finished: start again from the live layout
    assert kinds == {True}  # every kill landed mid-compaction
    res = run_cli("compact", "--store", str(store), "--study", "c")  # a rerun finishes the work
    assert res.returncode == 0, res.stderr
    assert is_compacted(store, "c") and not (store / "c" / SCRATCH).exists()
    _same(st.read_arrays(store, "c", ALL), ref)
    # no stray file: every array directory holds only its zarr.json and its shards
    for name in ALL:
        entries = {e.name for e in (store / "c" / name).iterdir()}
        assert "c" not in entries and all(e == "zarr.json" or e.replace(".", "").isdigit() for e in entries), name
    assert leftovers(store) == []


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


# ------------------------------------------------------------------ per-role compaction
ROLE_DESIGN = "orders = [4]\noversampling = [2]\nvalidation = 16\nqmc = 64\nbatch = 1"  # 70 + 16 + 64 rows
#: the CLI with per-role compaction from 40 blocks on (collocation 70 and qmc 64 rows are big roles)
ROLE_DRIVER = ("import sys, lvuq.sweep.runner as r; r.ROLE_COMPACT_BLOCKS = 40; from lvuq.cli import main; "
               "sys.exit(main(sys.argv[1:]))")
SAME = ("x", "y", "role", "role_index", "status", "error", "attempts", "newton_iterations", "sample")


def _staged_rows(store, study) -> int:
    folder = store / study / st.STAGING / "status" / "c"
    return sum(1 for p in folder.iterdir() if not p.name.startswith(".")) if folder.is_dir() else 0


@pytest.fixture(scope="module")
def staged(tmp_path_factory, cluster_address):
    """The reference run (no per-role compaction) and a run SIGKILLed after its first role was compacted,
    while the next role's samples were being written to the staging group: the driver's one worker
    pauses after its 76th evaluation (70 collocation samples, then the 6th qmc one, not yet written)
    and the driver and its cluster are killed there."""
    tmp = tmp_path_factory.mktemp("roles")
    ref_store = tmp / "ref.zarr"
    run_study(write_study(tmp / "ref", name="c", design=ROLE_DESIGN), store=ref_store, scheduler=cluster_address,
              analysis=False)
    logs = tmp / "calls"
    p = write_study(tmp, name="c", design=ROLE_DESIGN, model_opts=f'call_log = "{logs}"')
    store, stops = tmp / "st.zarr", tmp / "stops"
    proc = subprocess.Popen([sys.executable, "-c", ROLE_DRIVER, "run", str(p), "--store", str(store), "--no-analysis",
                             "--workers", "1"], env=stop_env(stops, "worker.evaluated#76:pause"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    wait_reached(stops, "worker.evaluated#76", proc)
    kill_group(proc)

    def resume(path):  # the same run, resumed on the session's cluster
        return [sys.executable, "-c", ROLE_DRIVER, "run", str(p), "--store", str(path), "--no-analysis",
                "--scheduler", cluster_address]

    return p, store, ref_store, logs, resume


def test_a_role_compacted_while_another_runs_reads_the_same(staged):
    p, store, ref_store, logs, _ = staged
    ref = st.read_arrays(ref_store, "c", ALL)
    ref_rows = load_results(ref_store, "c")
    assert is_compacted(store, "c") and (store / "c" / st.STAGING / "status" / "zarr.json").is_file()
    a = st.read_arrays(store, "c", ALL)
    coll, qmc = ref["role"] == 0, ref["role"] == 2
    done = (a["status"] == st.OK) | (a["status"] == st.FAILED)
    assert done[coll].all() and done[qmc].sum() == 5, "collocation finished, qmc under way"
    assert np.sum(a["status"] == st.RUNNING) == 1  # the 6th qmc sample, evaluated, not written
    assert not done[ref["role"] == 1].any()  # validation (a small role) runs last
    for k in SAME:  # finished rows, compacted or staged, read as in the reference; the rest as not done
        assert np.array_equal(np.asarray(a[k])[done].astype(object), np.asarray(ref[k])[done].astype(object)) \
            if np.asarray(a[k]).dtype.kind in "OUT" else np.array_equal(a[k][done], ref[k][done], equal_nan=True), k
    assert np.all(np.isnan(a["y"][~done])) and np.all(a["status"][~done] <= st.RUNNING)
    rows = load_results(store, "c")  # the query: the same columns and values for every finished row
    cols = [c for c in ref_rows.columns if c not in ("wall_time", "run_id", "host", "worker", "started_at",
                                                   "finished_at")]
    assert rows[done][cols].reset_index(drop=True).equals(ref_rows[done][cols].reset_index(drop=True))
    assert set(rows["run_id"][done]) == {st.read_attrs(store, "c")["runs"][0]["id"]}
    # xarray opens the group: the compacted role in full; staged rows join it at the next merge
    y = _xarray_y(store, "c")
    np.testing.assert_array_equal(y[coll], ref["y"][coll])
    assert count_files(store / "c" / "y") < 5  # the compacted role's rows are in shards, not per-sample files
    assert _staged_rows(store, "c") == int(done[qmc].sum() + np.sum(a["status"] == st.RUNNING))


#: where the driver's step of a per-role compaction (staged rows merged, a fresh staging group) is
#: SIGKILLed: mid-merge of the arrays, staged rows merged but the staging group not dropped, dropped
#: but not deleted, and while the new staging group is created
MERGE_KILLS = ("compact.scratch#1", "compact.renamed#2", "compact.switched#1", "compact.switched#5",
               "compact.switched#9", "compact.merged#1", "compact.staging_dropped#1", "compact.staging_array#3")


def test_per_role_compaction_sigkilled_at_every_step_then_the_run_finishes(staged, tmp_path):
    p, killed, ref_store, logs, resume = staged
    store = tmp_path / "st.zarr"
    shutil.copytree(killed, store)
    before = st.read_arrays(store, "c", ALL)
    before_rows = load_results(store, "c")
    merge = [sys.executable, "-c", "import sys; from lvuq.sweep.compact import compact_study; "
             "compact_study(sys.argv[1], 'c', force=True, keep_live=True)", str(store)]
    kinds = set()
    for k, point in enumerate(MERGE_KILLS):
        res = subprocess.run(merge, env=stop_env(tmp_path / f"stops{k}", point), capture_output=True, timeout=120)
        assert res.returncode == -9, (point, res.stderr)
        kinds.add(((store / "c" / SCRATCH).exists(), (store / "c" / st.STAGING).exists()))
        _same(st.read_arrays(store, "c", ALL), before)  # whatever the moment: lvuq reads the same rows
        assert load_results(store, "c").equals(before_rows)
        assert _xarray_y(store, "c").shape == before["y"].shape  # and xarray opens the group
    assert (True, True) in kinds and (False, True) in kinds, kinds  # mid-merge, and between merge and drop
    res = subprocess.run(resume(store), env=cli_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr  # merges what is left, runs the rest, compacts
    ref = st.read_arrays(ref_store, "c", ALL)
    after = st.read_arrays(store, "c", ALL)
    for k in SAME:
        assert np.array_equal(np.asarray(after[k]).astype(object), np.asarray(ref[k]).astype(object)) if \
            np.asarray(after[k]).dtype.kind in "OUT" else np.array_equal(after[k], ref[k], equal_nan=True), k
    assert is_compacted(store, "c") and leftovers(store) == []
    np.testing.assert_array_equal(_xarray_y(store, "c"), ref["y"])
    done = (before["status"] == st.OK) | (before["status"] == st.FAILED)
    calls = call_counts(logs)  # samples finished before the kill were never evaluated again
    assert all(calls[i] == (1 if before["status"][i] == st.OK else 2) for i in np.flatnonzero(done)), \
        {i: calls[i] for i in np.flatnonzero(done)}  # (a failed sample: its careful retry too)
    assert count_files(store / "c") < 60


def test_retry_failed_of_a_compacted_study_writes_staged_blocks(tmp_path, cluster_address):
    """Blocks of 4 with failed and ok samples: a --retry-failed run of the compacted study reads the
    ok rows through the overlay, stages its blocks, merges them; nothing else changes."""
    p = write_study(tmp_path, name="r", design="orders = [6]\noversampling = [2]\nvalidation = 40\nqmc = 92",
                    model_opts="fail_if = { x1 = 2.5 }")
    store = tmp_path / "st.zarr"
    run_study(p, store=store, scheduler=cluster_address, analysis=False)
    assert is_compacted(store, "r") and st.read_attrs(store, "r")["block"] == 4
    before = st.read_arrays(store, "r", ALL)
    failed = before["status"] == st.FAILED
    assert 0 < failed.sum() < 100
    out = run_study(p, store=store, scheduler=cluster_address, analysis=False, retry_failed=True)
    assert out["submitted"] == int(failed.sum()) and out["compaction"]["merged_staging"]
    after = st.read_arrays(store, "r", ALL)
    _same({k: v for k, v in after.items() if k not in ("run", "wall_time", "finished_at", "worker")} | {
        k: before[k] for k in ("run", "wall_time", "finished_at", "worker")}, before)
    assert np.array_equal(after["finished_at"][~failed], before["finished_at"][~failed])
    assert np.all(after["run"][failed] == 1) and np.all(after["run"][~failed] == 0)
    assert is_compacted(store, "r") and not (store / "r" / st.STAGING).exists()


def test_a_resumed_run_compacts_its_big_role_despite_stale_running_rows(staged, tmp_path, cluster_address,
                                                                         monkeypatch):
    import lvuq.sweep.runner as runner

    p, killed, ref_store, _, _ = staged
    store = tmp_path / "st.zarr"
    shutil.copytree(killed, store)
    a = st.read_arrays(store, "c", ["role", "status"])
    v = int(np.flatnonzero(a["role"] == 1)[0])
    st.mark_running(store, "c", v, a["status"].size)  # a validation sample left running by a killed run
    assert st.read_status(store, "c")[v] == st.RUNNING
    monkeypatch.setattr(runner, "ROLE_COMPACT_BLOCKS", 40)
    out = run_study(p, store=store, scheduler=cluster_address, analysis=False)
    assert [c["role"] for c in out["role_compactions"]] == ["qmc"] and out["compaction"]["merged_staging"]
    ref, after = st.read_arrays(ref_store, "c", SAME), st.read_arrays(store, "c", SAME)
    for k in SAME:
        assert np.array_equal(np.asarray(after[k]).astype(object), np.asarray(ref[k]).astype(object)), k

"""Readers take no lease and never see a torn row, while a driver writes, compacts or merges the study.

``lvuq status`` / ``query`` / the analysis (lvuq's readers) are checked at every step of a real
compaction and of a real merge (the compacting process paused there, lvuq.stophook), while a
driver's workers write rows, and against a process compacting and expanding the study in a loop.
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
from helpers import go_on, ishigami_y, stop_env, wait_reached, write_study

from lvuq.errors import StoreError
from lvuq.sweep import store as st
from lvuq.sweep.compact import expand_study, has_staging, is_compacted
from lvuq.sweep.query import load_results, status_counts
from lvuq.workflow.analysis import analyze_study
from lvuq.workflow.run import run_study

DESIGN = "orders = [4]\noversampling = [2]\nvalidation = 16\nqmc = 64\nbatch = 1"  # 150 rows, block 1
ROWS = ("x", "y", "role", "role_index", "status", "error", "attempts", "newton_iterations", "run", "sample")


def _xarray_y(store, study):
    import xarray as xr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a store mid-compaction opens without consolidated metadata
        return xr.open_zarr(store, group=study, chunks=None)["y"].values


def _same(a: dict, b: dict, keys=ROWS) -> None:
    for k in keys:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert np.array_equal(x.astype(object), y.astype(object)) if x.dtype.kind in "OUT" else \
            np.array_equal(x, y, equal_nan=True), k


def _consistent(a: dict) -> None:
    """Every row as a run leaves it: ok with the closed-form value, failed with a reason, or not done, no data."""
    ok, failed = a["status"] == st.OK, a["status"] == st.FAILED
    np.testing.assert_allclose(a["y"][ok, 0], ishigami_y(a["x"][ok]), rtol=1e-14, atol=1e-14)
    assert np.all(np.isnan(a["y"][~ok])) and all(a["error"][failed]) and not any(a["error"][~failed])


@pytest.fixture(scope="module")
def finished(tmp_path_factory, cluster_address):
    tmp = tmp_path_factory.mktemp("readers")
    p = write_study(tmp, name="r", design=DESIGN, model_opts="fail_if = { x1 = 2.9 }")
    store = tmp / "st.zarr"
    run_study(p, store=store, scheduler=cluster_address, analysis=False)
    return p, store


def _reference(store):
    return (st.read_arrays(store, "r", ROWS), load_results(store, "r"), status_counts(store, "r")["counts"],
            analyze_study(store, "r", write=False)["y"])


def _check(store, ref, analysis: bool = False) -> None:
    arrays, rows, counts, an = ref
    _same(st.read_arrays(store, "r", ROWS), arrays)
    assert load_results(store, "r").equals(rows)
    assert status_counts(store, "r")["counts"] == counts
    if analysis:
        got = analyze_study(store, "r", write=False)["y"]
        assert {k: got[k] for k in ("mean", "std", "sobol_total", "order")} == \
            {k: an[k] for k in ("mean", "std", "sobol_total", "order")}


def test_a_row_whose_data_is_written_before_its_status_reads_as_not_done_without_data(finished, tmp_path):
    """A worker writes a row's data, then its status: a read in between sees the row running, no data."""
    import shutil

    _, store = finished
    copy = tmp_path / "st.zarr"
    shutil.copytree(store, copy)
    before = st.read_arrays(copy, "r", ROWS)
    ok = np.flatnonzero(before["status"] == st.OK)
    failed = np.flatnonzero(before["status"] == st.FAILED)
    assert ok.size and failed.size
    g = st.open_study(copy, "r", mode="r+")
    g["status"][int(ok[0])] = st.RUNNING  # its data written, its status not yet
    g["status"][int(failed[0])] = st.PENDING
    got = st.read_arrays(copy, "r", ROWS)
    for i, code in ((ok[0], st.RUNNING), (failed[0], st.PENDING)):
        assert got["status"][i] == code and np.all(np.isnan(got["y"][i])) and got["error"][i] == ""
        assert got["attempts"][i] == 0 and got["run"][i] == -1 and got["newton_iterations"][i] == -1
    rest = np.setdiff1d(np.arange(before["status"].size), [ok[0], failed[0]])
    _same({k: np.asarray(got[k])[rest] for k in ROWS}, {k: np.asarray(before[k])[rest] for k in ROWS})
    _consistent(got)
    whole = st.read_arrays(copy, "r", ["y", "status", "error"], whole=True)  # the compaction's read: all kept
    assert np.array_equal(whole["y"], before["y"], equal_nan=True) and whole["error"][failed[0]] != ""


def test_readers_at_every_step_of_a_compaction(finished, tmp_path):
    _, src = finished
    store = tmp_path / "st.zarr"
    subprocess.run(["cp", "-a", str(src), str(store)], check=True)
    expand_study(store, "r")
    ref = _reference(store)
    points = ["compact.scratch#1", "compact.renamed#1", "compact.switched#1", "compact.switched#7",
              "compact.switched#13"]
    stops = tmp_path / "stops"
    proc = subprocess.Popen([sys.executable, "-m", "lvuq.cli", "compact", "--store", str(store), "--study", "r"],
                            env=stop_env(stops, ",".join(f"{p}:pause" for p in points)), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    for k, point in enumerate(points):
        wait_reached(stops, point, proc)
        _check(store, ref, analysis=k in (1, 3))
        np.testing.assert_array_equal(_xarray_y(store, "r"), ref[0]["y"])  # each array in one layout, whole
        go_on(stops, point)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert is_compacted(store, "r")
    _check(store, ref, analysis=True)


def test_readers_at_every_step_of_a_merge(finished, tmp_path, cluster_address):
    """A --retry-failed run of the compacted study stages its rows (the failed samples, failing again)
    and merges them at its end: paused there, the readers see the whole study."""
    p, src = finished
    store = tmp_path / "st.zarr"
    subprocess.run(["cp", "-a", str(src), str(store)], check=True)
    assert is_compacted(store, "r")
    keys = ("x", "y", "role", "role_index", "status", "error", "attempts", "sample")
    ref = st.read_arrays(store, "r", keys)
    assert np.sum(ref["status"] == st.FAILED) > 0
    points = ["compact.switched#1", "compact.switched#5", "compact.merged#1", "compact.staging_dropped#1"]
    stops = tmp_path / "stops"
    proc = subprocess.Popen([sys.executable, "-m", "lvuq.cli", "run", str(p), "--store", str(store), "--no-analysis",
                             "--retry-failed", "--scheduler", cluster_address],
                            env=stop_env(stops, ",".join(f"{p}:pause" for p in points)), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    seen_staging = []
    for point in points:
        wait_reached(stops, point, proc)
        seen_staging.append(has_staging(store, "r"))
        a = st.read_arrays(store, "r", list(keys) + ["run"])
        _same(a, ref, keys)
        assert set(a["run"][ref["status"] == st.FAILED]) == {1}  # the retried rows, from staging or merged
        assert status_counts(store, "r")["counts"] == {s: int(np.sum(ref["status"] == c))
                                                       for c, s in enumerate(st.STATUS)}
        go_on(stops, point)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert seen_staging == [True, True, True, False]  # merged into the arrays first, then dropped
    _same(st.read_arrays(store, "r", keys), ref, keys)


def test_readers_while_workers_write_rows(tmp_path, cluster_address):
    """Reads in a loop while a driver runs 3,000 samples: every read is consistent, row by row."""
    p = write_study(tmp_path, name="w", design="orders = [10]\noversampling = [2]\nvalidation = 200\nqmc = 2228",
                    model_opts="fail_if = { x1 = 3.0 }\ndelay = 0.002")
    store, stops = tmp_path / "st.zarr", tmp_path / "stops"
    proc = subprocess.Popen([sys.executable, "-m", "lvuq.cli", "run", str(p), "--store", str(store), "--no-analysis",
                             "--scheduler", cluster_address], env=stop_env(stops, "runner.result#3:pause"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def read() -> bool:
        try:
            a = st.read_arrays(store, "w", ["x", "y", "status", "error"])
        except StoreError as exc:  # being compacted: one line saying so
            assert "being compacted" in str(exc), exc
            return False
        _consistent(a)
        rows = load_results(store, "w")
        done = rows["status"] == "ok"
        np.testing.assert_allclose(rows["y"][done], ishigami_y(rows[["x1", "x2", "x3"]].to_numpy()[done]),
                                   rtol=1e-14, atol=1e-14)
        return bool(np.any(a["status"] <= st.RUNNING))

    wait_reached(stops, "runner.result#3", proc)  # all tasks submitted; the workers write on
    assert sum(read() for _ in range(5)) >= 1  # a study under way, seen consistent
    go_on(stops, "runner.result#3")
    while proc.poll() is None:
        read()
    _, err = proc.communicate()
    assert proc.returncode == 0, err
    final = st.read_arrays(store, "w", ["x", "y", "status", "error"])
    _consistent(final)
    assert final["status"].size == 3000 and np.all(final["status"] >= st.OK)


def test_readers_against_a_process_compacting_and_expanding(finished, tmp_path):
    _, src = finished
    store = tmp_path / "st.zarr"
    subprocess.run(["cp", "-a", str(src), str(store)], check=True)
    ref = st.read_arrays(store, "r", ROWS)
    loop = [sys.executable, "-c", "import sys; from lvuq.sweep.compact import compact_study, expand_study\n"
            "for _ in range(6):\n    expand_study(sys.argv[1], 'r'); compact_study(sys.argv[1], 'r')", str(store)]
    proc = subprocess.Popen(loop, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reads = busy = 0
    while proc.poll() is None:
        try:
            _same(st.read_arrays(store, "r", ROWS), ref)
            reads += 1
        except StoreError as exc:  # the one line a reader may get while the arrays are rewritten
            assert "is being compacted or extended by its driver" in str(exc), exc
            busy += 1
        y = _xarray_y(store, "r")  # xarray opens the group and reads, whatever the moment
        assert y.shape == ref["y"].shape
    _, err = proc.communicate()
    assert proc.returncode == 0, err
    assert reads > 0
    _same(st.read_arrays(store, "r", ROWS), ref)
    np.testing.assert_array_equal(_xarray_y(store, "r"), ref["y"])

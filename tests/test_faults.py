"""Faults with real processes: SIGKILL of the driver during sampling, extension, compaction and merge,
SIGKILL of a worker mid-batch, a full or read-only store, the store deleted under a running driver.

Each process is killed or paused at a named point (``LVUQ_TEST_STOP_AT``, lvuq.stophook), never by
a timer. Every case ends with a completed study or a one-line error; then ``lvuq run`` resumes to a
study equal to an uninterrupted run (every per-sample value; the Ishigami QoI exact to 1e-10), every
sample evaluated exactly once (samples done before the fault never again: the ``call_log`` testing
aid), and no temporary file, scratch copy or staging group left in the store.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers import (cli_env, fired, go_on, ishigami_y, kill_group, leftovers, run_cli, stop_env, wait_idle,
                     wait_reached, write_study)

from lvuq.sweep import store as st
from lvuq.sweep.compact import is_compacted
from lvuq.sweep.lease import lease_state
from lvuq.sweep.query import load_results
from lvuq.workflow.run import run_study

DESIGN = "orders = [4]\noversampling = [2]\nvalidation = 16\nqmc = 64\nbatch = 1"  # 70 + 16 + 64 rows, block 1
EXTENDED = DESIGN.replace("qmc = 64", "qmc = 94")
N, N_EXT = 150, 180
OPTS = "fail_if = { x1 = 2.9 }"  # a few failed samples, recorded with their reason
SAME = ("x", "role", "role_index", "status", "error", "attempts", "newton_iterations", "sample")
#: the CLI with per-role compaction from 40 blocks on (collocation 70 and qmc 64 rows are big roles)
ROLE_DRIVER = ("import sys, lvuq.sweep.runner as r; r.ROLE_COMPACT_BLOCKS = 40; from lvuq.cli import main; "
               "sys.exit(main(sys.argv[1:]))")


def call_counts(folder: Path) -> dict[int, int]:
    """sample -> number of evaluations (first attempts: a failed sample's careful retry is part of it)."""
    if not folder.is_dir():
        return {}
    out = {int(p.stem): sum("attempt=1 " in line for line in p.read_text().splitlines()) for p in folder.glob("*.log")}
    return {i: c for i, c in out.items() if c}


def _study(folder: Path, logs: Path | None = None, design: str = DESIGN, delay: float = 0.0) -> Path:
    opts = OPTS + (f'\ncall_log = "{logs}"' if logs else "") + (f"\ndelay = {delay}" if delay else "")
    return write_study(folder, name="f", design=design, model_opts=opts)


def _run_cmd(p: Path, store: Path, *extra: str, driver: str | None = None) -> list[str]:
    head = [sys.executable, "-c", driver] if driver else [sys.executable, "-m", "lvuq.cli"]
    return head + ["run", str(p), "--store", str(store), "--no-analysis", *extra]


def _killed(cmd: list[str], stops: Path, point: str, cluster_address: str | None = None) -> subprocess.CompletedProcess:
    """Run ``cmd`` until it SIGKILLs itself at ``point``; then wait for the tasks it left in flight."""
    res = subprocess.run(cmd, env=stop_env(stops, point), capture_output=True, text=True, timeout=300)
    assert res.returncode == -9, (point, res.returncode, res.stderr)
    if cluster_address:
        wait_idle(cluster_address)
    return res


def _equal_to(store: Path, ref: Path, n: int) -> None:
    a, b = st.read_arrays(store, "f", list(SAME) + ["y"]), st.read_arrays(ref, "f", list(SAME) + ["y"])
    assert a["status"].shape == (n,)
    for k in SAME:
        assert np.array_equal(np.asarray(a[k]).astype(object), np.asarray(b[k]).astype(object)), k
    np.testing.assert_allclose(a["y"], b["y"], rtol=1e-10, atol=0)
    ok = a["status"] == st.OK
    np.testing.assert_allclose(a["y"][ok, 0], ishigami_y(a["x"][ok]), rtol=1e-10, atol=1e-10)
    assert np.all((a["status"] == st.OK) | (a["status"] == st.FAILED)) and np.sum(a["status"] == st.FAILED) > 0


def _recovered(store: Path) -> None:
    assert is_compacted(store, "f") and leftovers(store) == [], leftovers(store)
    assert lease_state(store, "f")["state"] == "released"


def _once(before: dict, after: dict, done: np.ndarray, n: int) -> None:
    """Samples done before the fault were evaluated once, before it; every other one exactly once after."""
    assert all(before.get(int(i), 0) == 1 and int(i) not in after for i in np.flatnonzero(done)), "re-evaluated"
    assert {i: c for i, c in after.items()} == {int(i): 1 for i in np.flatnonzero(~done)}
    assert set(before) | set(after) == set(range(n))


@pytest.fixture(scope="module")
def refs(tmp_path_factory, cluster_address):
    """The study (150 rows) and its extension (180 rows), each run uninterrupted."""
    tmp = tmp_path_factory.mktemp("faults")
    out = {}
    for name, design in (("small", DESIGN), ("extended", EXTENDED)):
        store = tmp / f"{name}.zarr"
        run_study(_study(tmp / name, design=design), store=store, scheduler=cluster_address, analysis=False)
        out[name] = store
    return out


def _done(store: Path) -> np.ndarray:
    s = st.read_status(store, "f")
    return (s == st.OK) | (s == st.FAILED)


# ------------------------------------------------------------------ the driver SIGKILLed
@pytest.mark.parametrize("point", ["runner.result#1", "runner.result#60"])
def test_driver_killed_during_sampling(point, refs, tmp_path, cluster_address):
    store = tmp_path / "st.zarr"
    _killed(_run_cmd(_study(tmp_path / "a", tmp_path / "calls1"), store, "--scheduler", cluster_address),
            tmp_path / "stops", point, cluster_address)
    done = _done(store)
    assert 0 < done.sum() < N and lease_state(store, "f")["state"] == "stale"
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    _once(call_counts(tmp_path / "calls1"), call_counts(tmp_path / "calls2"), done, N)


def test_driver_and_its_cluster_killed_during_sampling(refs, tmp_path, cluster_address):
    """The driver with its own LocalCluster, all its processes SIGKILLed at once (a killed batch job):
    the samples its workers were evaluating are lost and run again, exactly once more."""
    store, stops = tmp_path / "st.zarr", tmp_path / "stops"
    p = _study(tmp_path / "a", tmp_path / "calls1", delay=0.02)
    proc = subprocess.Popen(_run_cmd(p, store, "--workers", "2"), env=stop_env(stops, "runner.result#30:pause"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    wait_reached(stops, "runner.result#30", proc)
    kill_group(proc)  # driver, nannies and workers: nothing of that run writes any more
    done = _done(store)
    assert 0 < done.sum() < N
    before = call_counts(tmp_path / "calls1")
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    after = call_counts(tmp_path / "calls2")
    assert all(before[int(i)] == 1 and int(i) not in after for i in np.flatnonzero(done))
    assert after == {int(i): 1 for i in np.flatnonzero(~done)}  # once in the resumed run; some also before


@pytest.mark.parametrize("point", ["compact.switched#2", "prepare.resized#3", "prepare.rows", "runner.result#5"])
def test_driver_killed_while_extending(point, refs, tmp_path, cluster_address):
    """Extending a finished (compacted) study: killed while expanding it, resizing, writing the new rows
    or running them; readers see the study as it was (150 rows) until the extension is complete."""
    store = tmp_path / "st.zarr"
    shutil.copytree(refs["small"], store)
    before = st.read_arrays(store, "f", list(SAME) + ["y", "finished_at"])
    _killed(_run_cmd(_study(tmp_path / "a", tmp_path / "calls1", EXTENDED), store, "--scheduler", cluster_address),
            tmp_path / "stops", point, cluster_address)
    rows = load_results(store, "f")  # a reader: the old study, or the old rows and the new ones being run
    assert len(rows) in (N, N_EXT) and run_cli("status", "--store", str(store)).returncode == 0
    np.testing.assert_array_equal(rows["x1"][:N], before["x"][:, 0])
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2", EXTENDED), store,
                            "--scheduler", cluster_address)[3:])
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["extended"], N_EXT)
    _recovered(store)
    after = st.read_arrays(store, "f", ["finished_at"])["finished_at"]
    np.testing.assert_array_equal(after[:N], before["finished_at"])  # the old rows were never run again
    calls = call_counts(tmp_path / "calls1")
    for i, c in call_counts(tmp_path / "calls2").items():
        calls[i] = calls.get(i, 0) + c
    assert calls == {i: 1 for i in range(N, N_EXT)}


@pytest.mark.parametrize("point", ["compact.scratch#1", "compact.renamed#4", "compact.switched#7",
                                   "compact.switched#13"])
def test_driver_killed_while_compacting(point, refs, tmp_path, cluster_address):
    """The run's final compaction killed: every reader sees the finished study; the next run finishes it."""
    store = tmp_path / "st.zarr"
    logs = tmp_path / "calls"
    _killed(_run_cmd(_study(tmp_path / "a", logs), store, "--scheduler", cluster_address), tmp_path / "stops", point,
            cluster_address)
    assert _done(store).all()
    _equal_to(store, refs["small"], N)  # through lvuq's readers: every value, whatever the layouts
    import xarray as xr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # opened without consolidated metadata until the compaction ends
        y = xr.open_zarr(store, group="f", chunks=None)["y"].values
    np.testing.assert_array_equal(y, st.read_arrays(refs["small"], "f", ["y"])["y"])
    res = run_cli(*_run_cmd(_study(tmp_path / "b", logs), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 0 and "nothing to run" in res.stderr, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    assert call_counts(logs) == {i: 1 for i in range(N)}


@pytest.mark.parametrize("point", ["compact.staging_array#3", "compact.switched#15", "compact.merged#1",
                                   "compact.staging_dropped#1", "compact.merged#2"])
def test_driver_killed_while_merging_staged_rows(point, refs, tmp_path, cluster_address):
    """Per-role compaction (collocation, then qmc, compacted when finished; validation staged): killed
    while creating the staging group, merging staged rows or dropping the merged staging group."""
    store = tmp_path / "st.zarr"
    _killed(_run_cmd(_study(tmp_path / "a", tmp_path / "calls1"), store, "--scheduler", cluster_address,
                     driver=ROLE_DRIVER), tmp_path / "stops", point, cluster_address)
    done = _done(store)
    assert done.sum() >= 70  # the collocation role was finished and compacted
    rows = load_results(store, "f")
    ref_rows = load_results(refs["small"], "f")
    cols = ["x1", "x2", "x3", "y", "status", "error", "role", "role_index"]
    assert rows[done][cols].reset_index(drop=True).equals(ref_rows[done][cols].reset_index(drop=True))
    res = subprocess.run(_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address,
                                  driver=ROLE_DRIVER), env=cli_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    _once(call_counts(tmp_path / "calls1"), call_counts(tmp_path / "calls2"), done, N)


# ------------------------------------------------------------------ a worker SIGKILLed
def test_worker_killed_mid_batch(refs, tmp_path):
    """A worker of the driver's own cluster kills itself at its 3rd evaluation, mid-batch (batches of 8 in
    blocks of 2, evaluated together and written together): Dask runs the batch again elsewhere; the run
    completes; only that batch's samples ran twice."""
    store, stops, logs = tmp_path / "st.zarr", tmp_path / "stops", tmp_path / "calls"
    p = _study(tmp_path / "a", logs, design=DESIGN.replace("batch = 1", "batch = 8"))
    res = subprocess.run(_run_cmd(p, store, "--workers", "2"), env=stop_env(stops, "worker.evaluated#3"),
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    victim = fired(stops, "worker.evaluated#3")
    assert victim is not None
    _equal_to(store, refs["small"], N)
    _recovered(store)
    lines = {int(f.stem): [ln for ln in f.read_text().splitlines() if "attempt=1 " in ln] for f in logs.glob("*.log")}
    by_victim = {i for i, ls in lines.items() if any(f"pid={victim} " in line for line in ls)}
    twice = {i for i, ls in lines.items() if len(ls) > 1}
    assert set(lines) == set(range(N))
    # the victim's first batch, evaluated but unwritten, ran again elsewhere; nothing else twice
    assert len(twice) == 8 and max(twice) - min(twice) == 7 and twice <= by_victim, (twice, by_victim)
    assert all(len(ls) <= 2 for ls in lines.values())
    assert np.all(st.read_arrays(store, "f", ["run"])["run"] == 0)  # one run, nothing lost


# ------------------------------------------------------------------ the store's file system
def _mount_tmpfs(path: Path, size: str) -> None:
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)


def _remount(path: Path, opts: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{opts}", str(path)], check=True)


@pytest.fixture
def tmpfs(tmp_path):
    """A mount point for a small tmpfs (root only: mounting needs CAP_SYS_ADMIN)."""
    import os

    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root; a full or read-only file system cannot be made otherwise")
    probe = tmp_path / "probe"
    probe.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(probe)],
                      capture_output=True).returncode != 0:
        pytest.skip("mount -t tmpfs is not permitted here (a container without CAP_SYS_ADMIN)")
    subprocess.run(["umount", str(probe)], check=True)
    mounts = []

    def mount(name: str, size: str) -> Path:
        path = tmp_path / name
        _mount_tmpfs(path, size)
        mounts.append(path)
        return path

    yield mount
    for path in mounts:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_store_file_system_full(refs, tmp_path, tmpfs, cluster_address):
    """150 one-sample blocks need ~6 MB of 4 kB tmpfs pages; the file system has 1.5 MB: the run ends
    with one line; with room again, the same command finishes the study."""
    fs = tmpfs("full", "1536k")
    store = fs / "st.zarr"
    res = run_cli(*_run_cmd(_study(tmp_path / "a", tmp_path / "calls1"), store, "--scheduler", cluster_address)[3:])
    wait_idle(cluster_address)
    assert res.returncode in (1, 2), res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("lvuq: error:") and "No space left on device" in last, res.stderr
    assert "Traceback" not in res.stderr
    assert [p for p in leftovers(store) if p.endswith(".partial")] == []  # no half-written file
    done = _done(store) if (store / "f" / "status" / "zarr.json").is_file() else np.zeros(N, bool)
    _remount(fs, "size=64m")
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    after = call_counts(tmp_path / "calls2")
    assert all(int(i) not in after for i in np.flatnonzero(done))
    assert set(after) | {int(i) for i in np.flatnonzero(done)} == set(range(N))


def _paused_in_worker(tmp_path: Path, store: Path) -> tuple[subprocess.Popen, Path]:
    """A driver with its own cluster of one worker, which pauses after its 10th evaluation (9 samples
    written, the 10th evaluated but not written)."""
    stops = tmp_path / "stops"
    proc = subprocess.Popen(_run_cmd(_study(tmp_path / "a", tmp_path / "calls1"), store, "--workers", "1"),
                            env=stop_env(stops, "worker.evaluated#10:pause"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    wait_reached(stops, "worker.evaluated#10", proc)
    return proc, stops


def _remount_ro(path: Path) -> None:
    """Remount read-only (retried while a heartbeat write holds a file open: EBUSY)."""
    import time

    for _ in range(200):
        if subprocess.run(["mount", "-o", "remount,ro", str(path)], capture_output=True).returncode == 0:
            return
        time.sleep(0.01)
    raise AssertionError(f"cannot remount {path} read-only")


def test_read_only_store(refs, tmp_path, tmpfs, cluster_address):
    """A store made read-only under a running driver: one line; a new driver on the read-only store
    refuses with one line before writing anything, readers work; writable again, the run resumes."""
    fs = tmpfs("ro", "64m")
    store = fs / "st.zarr"
    proc, stops = _paused_in_worker(tmp_path, store)
    _remount_ro(fs)
    go_on(stops, "worker.evaluated#10")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    last = err.strip().splitlines()[-1]
    assert last == (f"lvuq: error: {store}/f: the workers cannot write the store: Read-only file system; "
                    f"{N - 9} of {N} samples are not done - run the same command again once the store is "
                    "writable"), err
    assert "Traceback" not in err
    done = _done(store)
    assert done.sum() == 9
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert res.stderr.strip() == (f"lvuq: error: {store}/f: cannot take the study's lease: Read-only file system")
    assert not (tmp_path / "calls2").exists()
    assert run_cli("status", "--store", str(store)).returncode == 0
    assert run_cli("query", "--store", str(store), "--study", "f").returncode == 0
    _remount(fs, "rw")
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    _once(call_counts(tmp_path / "calls1"), call_counts(tmp_path / "calls2"), done, N)


def test_store_deleted_under_a_running_driver(refs, tmp_path, cluster_address):
    store = tmp_path / "st.zarr"
    proc, stops = _paused_in_worker(tmp_path, store)
    shutil.rmtree(store)
    go_on(stops, "worker.evaluated#10")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    last = err.strip().splitlines()[-1]
    assert last == ("lvuq: error: study 'f': its lease " + str(store / "f" / "_lease" / "0")
                    + " vanished (store folder deleted or moved?); stopped before writing more"), err
    assert "Traceback" not in err
    assert not store.exists()  # neither the driver nor its worker recreated pieces of it
    res = run_cli(*_run_cmd(_study(tmp_path / "b", tmp_path / "calls2"), store, "--scheduler", cluster_address)[3:])
    assert res.returncode == 0, res.stderr
    _equal_to(store, refs["small"], N)
    _recovered(store)
    assert call_counts(tmp_path / "calls2") == {i: 1 for i in range(N)}  # a new study, each sample once

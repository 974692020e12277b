"""Resume after SIGKILL of the driver and of a worker; an external scheduler and workers.

The driver runs as a subprocess (``python -m lvuq.cli run ...``) and is
killed at random moments (after a random number of samples is recorded);
rerunning the same command must give the same rows and values as an
uninterrupted run. A worker process of a real ``dask scheduler`` + two
``dask worker`` cluster is killed mid-task; its samples are rerun elsewhere
and never recorded as failed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from helpers import (ENV1, call_counts, cli_env, ishigami_y, run_cli,
                            store_rows, write_study)

from lvuq.sweep import store as st
from lvuq.workflow.run import run_study

DESIGN = "orders = [1, 2]\noversampling = [1, 2]\nvalidation = 8\nqmc = 12"  # 20 + 8 + 12 = 40 samples
N = 40


def _n_ok(store: Path, study: str) -> int:
    try:
        return int(np.sum(st.read_status(store, study) == st.OK))
    except Exception:  # noqa: BLE001 - store not created yet
        return -1


def _wait(pred, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _compare(store: Path, ref: Path, study: str) -> None:
    a, b = store_rows(store, study), store_rows(ref, study)
    for k in ("x", "role", "role_index", "status"):
        assert np.array_equal(a[k], b[k]), k
    np.testing.assert_array_equal(a["y"], b["y"])
    assert np.all(a["status"] == st.OK)
    np.testing.assert_allclose(a["y"][:, 0], ishigami_y(a["x"]), rtol=1e-14, atol=1e-14)


def test_resume_after_driver_sigkill(tmp_path, cluster_address):
    logs = tmp_path / "calls"
    p = write_study(tmp_path, name="kill", design=DESIGN, model_opts=f'delay = 0.06\ncall_log = "{logs}"')
    ref = tmp_path / "ref.zarr"
    out = run_study(p, store=ref, scheduler=cluster_address, analysis=False)
    assert out["counts"]["ok"] == N
    store = tmp_path / "st.zarr"
    rng = np.random.default_rng(20261213)
    cmd = [sys.executable, "-m", "lvuq.cli", "run", str(p), "--store", str(store), "--no-analysis", "--workers", "2"]
    moments = []
    for kill in range(3):
        start = _n_ok(store, "kill")
        target = int(rng.integers(max(start, 0) + 2, max(start, 0) + 10))  # a random moment mid-run
        extra = float(rng.uniform(0.0, 0.08))
        proc = subprocess.Popen(cmd, env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            _wait(lambda: _n_ok(store, "kill") >= target, 60, f"{target} samples")
            time.sleep(extra)
            children = psutil.Process(proc.pid).children(recursive=True)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
        moments.append(_n_ok(store, "kill"))
        # the driver's worker processes go away with it (no orphans keep writing)
        gone, alive = psutil.wait_procs(children, timeout=15)
        for c in alive:  # started by the killed driver: end them by pid, then fail
            c.kill()
        assert not alive, [c.pid for c in alive]
        assert 0 < moments[-1] < N, moments
    # resume on the module's cluster with the same command line otherwise
    left = st.read_status(store, "kill")
    n_running = int(np.sum(left == st.RUNNING))
    res = run_cli("run", str(p), "--store", str(store), "--no-analysis", "--scheduler", cluster_address)
    assert res.returncode == 0, res.stderr
    assert (f"{n_running} samples left 'running'" in res.stderr) == (n_running > 0), res.stderr
    assert f"{N - int(np.sum(left == st.OK))} of {N} samples to run" in res.stderr
    _compare(store, ref, "kill")
    status = run_cli("status", "--store", str(store), "--format", "json")
    assert json.loads(status.stdout)["kill"]["counts"] == {"pending": 0, "running": 0, "ok": N, "failed": 0}


@pytest.fixture(scope="module")
def external_cluster(tmp_path_factory):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1."""
    folder = tmp_path_factory.mktemp("dask")
    sfile = folder / "scheduler.json"
    env = dict(os.environ, **ENV1)
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--dashboard-address", ":0", "--scheduler-file", str(sfile)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait(sfile.is_file, 30, "scheduler file")
        for _ in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sfile),
                 "--nthreads", "1", "--host", "127.0.0.1", "--dashboard-address", ":0", "--no-dashboard"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(scheduler_file=str(sfile), set_as_default=False) as c:
            c.wait_for_workers(2, timeout=60)
            address = c.scheduler.address
        yield {"scheduler_file": sfile, "address": address}
    finally:
        try:
            from distributed import Client

            with Client(scheduler_file=str(sfile), timeout=5, set_as_default=False) as c:
                c.shutdown()  # scheduler and workers close together
        except Exception:  # noqa: BLE001 - fall back to SIGTERM below
            pass
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_worker_sigkill_mid_task_on_an_external_cluster(tmp_path, external_cluster):
    from distributed import Client

    logs = tmp_path / "calls"
    design = "orders = [1]\noversampling = [1, 2]\nvalidation = 2\nqmc = 4"
    p = write_study(tmp_path, name="wk", design=design, model_opts=f'delay = 0.2\ncall_log = "{logs}"')
    n = 14
    ref = tmp_path / "ref.zarr"  # the same study (delay is not part of the spec), uninterrupted
    p_ref = write_study(tmp_path / "ref", name="wk", design=design, model_opts=f'call_log = "{logs}"')
    res = run_cli("run", str(p_ref), "--store", str(ref), "--no-analysis", "--scheduler", external_cluster["address"])
    assert res.returncode == 0, res.stderr
    shutil.rmtree(logs)  # count the evaluations of the interrupted run only
    store = tmp_path / "st.zarr"
    proc = subprocess.Popen([sys.executable, "-m", "lvuq.cli", "run", str(p), "--store", str(store), "--no-analysis",
                             "--scheduler-file", str(external_cluster["scheduler_file"])],
                            env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait(lambda: _n_ok(store, "wk") >= 3, 60, "3 samples")
        with Client(scheduler_file=str(external_cluster["scheduler_file"]), set_as_default=False) as c:
            pids = c.run(os.getpid)
            running = {addr: list(v) for addr, v in c.processing().items()}
            victim = next(addr for addr, keys in running.items() if keys)
            killed_keys = running[victim]
            os.kill(pids[victim], signal.SIGKILL)  # the worker process (its nanny restarts it)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    a = store_rows(store, "wk")
    assert np.all(a["status"] == st.OK) and np.all(a["attempts"] == 1)
    _compare(store, ref, "wk")
    # the sample that was running on the killed worker was evaluated again (elsewhere), not failed
    from lvuq.sweep.runner import key_samples

    killed = [i for k in killed_keys for i in key_samples(k)]
    calls = call_counts(logs)
    assert any(calls[i] >= 2 for i in killed), (killed, calls)
    assert len(calls) == n

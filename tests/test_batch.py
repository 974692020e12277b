"""Batched tasks (issue 14): the same results as one-sample tasks; a worker killed mid-batch loses nothing."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
from helpers import call_counts, ishigami_y, write_study

from lvuq.sweep import store as st
from lvuq.sweep.provenance import run_records
from lvuq.sweep.runner import key_samples
from lvuq.workflow.run import run_study

# 2 * 84 collocation + 40 validation + 92 qmc = 300 samples; x1 > 2.5 fails (recorded, retried once)
DESIGN = "orders = [6]\noversampling = [2]\nvalidation = 40\nqmc = 92"
OPTS = "fail_if = { x1 = 2.5 }\nfail_if_not_careful = { x2 = 2.8 }"
COMPARED = ("x", "y", "role", "role_index", "status", "error", "attempts", "newton_iterations")


def _run(tmp_path, name: str, batch: str, cluster_address):
    p = write_study(tmp_path / name, name="b", design=DESIGN + batch, model_opts=OPTS)
    store = tmp_path / f"{name}.zarr"
    out = run_study(p, store=store, scheduler=cluster_address, analysis=False)
    return store, out


def test_batched_tasks_equal_one_sample_tasks(tmp_path, cluster_address):
    one, out1 = _run(tmp_path, "one", "\nbatch = 1", cluster_address)
    auto, out2 = _run(tmp_path, "auto", "", cluster_address)
    fixed, out3 = _run(tmp_path, "fixed", "\nbatch = 37", cluster_address)
    a = st.read_arrays(one, "b", list(COMPARED) + ["run", "worker"])
    assert st.read_attrs(one, "b")["block"] == 1 and out1["batch"] == 1
    assert st.read_attrs(auto, "b")["block"] == 4 and out2["batch"] >= 4
    assert out3["batch"] == 40  # 37 rounded up to whole blocks of 4
    assert out1["counts"]["failed"] > 0 and np.any(a["attempts"] == 2)
    for store in (auto, fixed):
        b = st.read_arrays(store, "b", list(COMPARED) + ["run"])
        for k in COMPARED:
            np.testing.assert_array_equal(b[k], a[k], err_msg=k)
        assert np.all(b["run"] == 0)
    ok = a["status"] == st.OK
    np.testing.assert_allclose(a["y"][ok, 0], ishigami_y(a["x"][ok]), rtol=1e-14, atol=1e-14)
    assert np.all(a["run"] == 0) and all(str(w).startswith("tcp://") for w in a["worker"])
    assert run_records(st.read_attrs(fixed, "b"))[0]["batch"] == 40


def test_worker_killed_mid_batch_loses_nothing_and_duplicates_nothing(tmp_path):
    from distributed import Client, LocalCluster

    logs = tmp_path / "calls"
    p = write_study(tmp_path, name="k", design="orders = [1]\noversampling = [2]\nvalidation = 4\nqmc = 28\nbatch = 8",
                    model_opts=f'delay = 0.05\ncall_log = "{logs}"')
    n = 8 + 4 + 28  # orders [1], oversampling [2] with 3 inputs: 8 collocation
    store = tmp_path / "st.zarr"
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as lc, Client(lc) as c:
        result = {}
        runner = threading.Thread(target=lambda: result.update(
            run_study(p, store=store, scheduler=lc.scheduler_address, analysis=False)))
        runner.start()
        t0 = time.monotonic()
        victim = None
        while victim is None and time.monotonic() - t0 < 60:
            time.sleep(0.05)
            try:
                done = int(np.sum(st.read_status(store, "k") == st.OK))
            except Exception:  # noqa: BLE001 - store not created yet
                continue
            running = {w: [k for k in keys if k.startswith("lvuq-k-")] for w, keys in c.processing().items()}
            busy = [w for w, keys in running.items() if keys]
            if done >= 8 and busy:
                victim = busy[0]
                killed = [i for k in running[victim] for i in key_samples(k)]
                os.kill(c.run(os.getpid, workers=[victim])[victim], signal.SIGKILL)  # mid-batch
        runner.join(120)
    assert victim is not None and not runner.is_alive()
    a = st.read_arrays(store, "k", ["x", "y", "status", "run", "finished_at"])
    assert result["lost"] == [] and result["counts"]["ok"] == n
    assert np.all(a["status"] == st.OK) and np.all(a["run"] == 0)
    np.testing.assert_allclose(a["y"][:, 0], ishigami_y(a["x"]), rtol=1e-14, atol=1e-14)
    calls = call_counts(logs)
    assert set(calls) == set(range(n))
    twice = {i for i, c in calls.items() if c > 1}
    # only samples of the batch(es) on the killed worker ran again, and at most once more
    assert twice <= set(killed), (twice, killed)
    assert all(c <= 2 for c in calls.values())

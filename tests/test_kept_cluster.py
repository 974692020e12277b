"""The kept local cluster (``lvuq cluster start / status / stop``), on real worker processes.

Each test starts its own kept cluster in a folder of its own (``LVUQ_CLUSTER_DIR``)
and stops it; ``lvuq run`` is run as users run it, in a subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import ishigami_y, run_cli, store_rows, write_study

ISHIGAMI_DESIGN = "orders = [3]\noversampling = [2]\nvalidation = 0\nqmc = 0"


@pytest.fixture
def kept_dir(tmp_path, monkeypatch):
    """A folder for one test's kept cluster; whatever runs there is stopped at the end."""
    folder = tmp_path / "kept"
    monkeypatch.setenv("LVUQ_CLUSTER_DIR", str(folder))
    yield folder
    run_cli("cluster", "stop")


def _start(*extra: str) -> dict:
    p = run_cli("cluster", "start", *extra, timeout=180)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def _status() -> dict:
    p = run_cli("cluster", "status")
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def _gone(pid: int, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        if Path(f"/proc/{pid}/stat").is_file() and Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
            return True  # ended, not yet reaped
        time.sleep(0.1)
    return False


def _workers_prepared(state: dict) -> list[int]:
    """How many model states each worker of the kept cluster keeps (lvuq.models.prepared)."""
    from distributed import Client

    from lvuq.models.registry import prepared_states

    with Client(scheduler_file=state["scheduler_file"], timeout="10s") as c:
        return sorted(c.run(lambda: len(prepared_states())).values())


def test_start_run_status_stop(kept_dir, tmp_path):
    state = _start("--workers", "2")
    assert state["running"] and state["workers"] == 2 and state["tls"] is False
    assert stat.S_IMODE(kept_dir.stat().st_mode) == 0o700
    for name in ("kept.json", "scheduler.json"):
        assert stat.S_IMODE((kept_dir / name).stat().st_mode) == 0o600
    st = _status()
    assert st["running"] and st["pid"] == state["pid"] and st["workers_connected"] == 2

    # lvuq run with no cluster option runs on it: right results, and its workers keep the model
    study = write_study(tmp_path, "ish", design=ISHIGAMI_DESIGN)
    p = run_cli("run", str(study), "--store", str(tmp_path / "s.zarr"), timeout=300)
    assert p.returncode == 0, p.stderr
    assert "on the kept local cluster: 2 workers at " + state["address"] in p.stderr
    r = store_rows(tmp_path / "s.zarr", "ish")
    assert np.all(r["status"] == 2)
    np.testing.assert_allclose(r["y"][:, 0], ishigami_y(r["x"]), rtol=1e-12, atol=1e-12)
    assert max(_workers_prepared(state)) >= 1

    # a command naming a cluster starts its own
    p = run_cli("run", str(write_study(tmp_path / "b", "ish2", design=ISHIGAMI_DESIGN)), "--store",
                str(tmp_path / "s2.zarr"), "--workers", "1", "--no-analysis", timeout=300)
    assert p.returncode == 0, p.stderr
    assert "kept local cluster" not in p.stderr

    # a second start is refused, one line, exit 2; the running one is untouched
    p = run_cli("cluster", "start")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert "running already" in p.stderr and str(state["pid"]) in p.stderr
    assert _status()["pid"] == state["pid"]

    p = run_cli("cluster", "stop")
    assert p.returncode == 0 and f"pid {state['pid']}" in p.stderr
    assert _gone(state["pid"])
    assert not (kept_dir / "kept.json").exists() and not (kept_dir / "scheduler.json").exists()
    assert _status()["running"] is False
    assert "no kept cluster" in run_cli("cluster", "stop").stderr

    # with none running, lvuq run starts its own local cluster again
    p = run_cli("run", str(study), "--store", str(tmp_path / "s3.zarr"), "--no-analysis", timeout=300)
    assert p.returncode == 0, p.stderr
    assert "kept local cluster" not in p.stderr


def test_killed_kept_cluster_is_recognised(kept_dir, tmp_path):
    state = _start("--workers", "1")
    os.killpg(state["pid"], signal.SIGKILL)  # the cluster and its workers, as a crash or an OOM kill would
    assert _gone(state["pid"])
    assert (kept_dir / "kept.json").exists()  # left behind ...
    assert _status()["running"] is False  # ... recognised as gone, and removed
    assert not (kept_dir / "kept.json").exists()
    study = write_study(tmp_path, "ish", design=ISHIGAMI_DESIGN)
    p = run_cli("run", str(study), "--store", str(tmp_path / "s.zarr"), "--no-analysis", timeout=300)
    assert p.returncode == 0, p.stderr
    assert "kept local cluster" not in p.stderr


def test_idle_timeout_ends_it(kept_dir):
    state = _start("--workers", "1", "--idle-timeout", "2s")
    assert state["idle_timeout"] == 2.0
    assert _gone(state["pid"], timeout=60)
    assert not (kept_dir / "kept.json").exists()
    assert "idle for 2 s" in (kept_dir / "cluster.log").read_text()


def test_tls_kept_cluster(kept_dir, tmp_path):
    cfg = tmp_path / "cluster.toml"
    cfg.write_text("[local]\nsecurity = true\n")
    state = _start("--workers", "1", "--cluster-config", str(cfg))
    assert state["tls"] and state["address"].startswith("tls://")
    assert stat.S_IMODE((kept_dir / "client-key.pem").stat().st_mode) == 0o600
    study = write_study(tmp_path, "ish", design=ISHIGAMI_DESIGN)
    p = run_cli("run", str(study), "--store", str(tmp_path / "s.zarr"), timeout=300)
    assert p.returncode == 0, p.stderr
    assert "on the kept local cluster" in p.stderr
    assert np.all(store_rows(tmp_path / "s.zarr", "ish")["status"] == 2)
    assert _status()["workers_connected"] == 1
    run_cli("cluster", "stop")
    assert not (kept_dir / "client-key.pem").exists()


@pytest.mark.parametrize("args, words", [
    (["--idle-timeout", "soon"], ["--idle-timeout", "'soon'"]),
    (["--workers", "0"], ["--workers", "0"]),
])
def test_bad_start_options(kept_dir, args, words):
    p = run_cli("cluster", "start", *args)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and all(w in p.stderr for w in words)
    assert not (kept_dir / "kept.json").exists()


def test_folder_others_may_write_is_refused(kept_dir):
    kept_dir.mkdir(mode=0o700)
    os.chmod(kept_dir, 0o777)
    p = run_cli("cluster", "start")
    assert p.returncode != 0 and "not writable by others" in p.stderr and str(kept_dir) in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1

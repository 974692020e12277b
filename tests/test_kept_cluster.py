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
    p = run_cli("cluster", "status", "--format", "json")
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
    text = run_cli("cluster", "status").stdout  # the default: lines for a reader
    assert text.startswith(f"kept cluster running at {state['address']} (pid {state['pid']}, ") and \
        "2 of 2 connected, 1 thread each" in text and state["scheduler_file"] in text, text

    # lvuq run with no cluster option runs on it: right results, and its workers keep the model
    study = write_study(tmp_path, "ish", design=ISHIGAMI_DESIGN)
    p = run_cli("run", str(study), "--store", str(tmp_path / "s.zarr"), timeout=300)
    assert p.returncode == 0, p.stderr
    assert "on the kept local cluster: 2 workers at " + state["address"] in p.stderr
    assert "hint:" not in p.stderr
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
    assert run_cli("cluster", "status").stdout.startswith("no kept cluster is running (state folder ")
    assert "no kept cluster" in run_cli("cluster", "stop").stderr

    # with none running, lvuq run starts its own local cluster again, and says how to keep one
    p = run_cli("run", str(study), "--store", str(tmp_path / "s3.zarr"), "--no-analysis", timeout=300)
    assert p.returncode == 0, p.stderr
    assert "kept local cluster" not in p.stderr
    assert "hint: for many small studies, `lvuq cluster start` keeps a local cluster running" in p.stderr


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


# ---- drivers forked by the kept cluster's fork server ------------------------------------------------------


def _slow_study(folder: Path, n_order: int = 4, seconds: float = 0.2) -> Path:
    """A python model that takes ``seconds`` per sample: y = x1 + 2 x2 (exact mean 1.0 + 1.0)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "slow.py").write_text(f"import time\n\ndef f(x1, x2):\n    time.sleep({seconds})\n"
                                    "    return {'y': x1 + 2 * x2}\n")
    study = folder / "slow.toml"
    study.write_text('[study]\nname = "slow"\nmodel = "python"\n[model]\nfunction = "slow:f"\nqois = ["y"]\n'
                     '[inputs.x1]\ndistribution = "normal"\nmean = 1.0\nstd = 0.2\n'
                     '[inputs.x2]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n'
                     f"[design]\norders = [{n_order}]\noversampling = [2]\nvalidation = 0\nqmc = 0\n")
    return study


def _popen(*args: str, env: dict | None = None):
    import subprocess
    import sys

    from helpers import cli_env

    return subprocess.Popen([sys.executable, "-m", "lvuq.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(cli_env(), **(env or {})))


def _last_run(store: Path, study: str) -> dict:
    from lvuq.sweep.store import read_attrs

    return read_attrs(store, study)["runs"][-1]


def test_run_is_forked_by_the_kept_cluster(kept_dir, tmp_path):
    """``lvuq run`` on a kept cluster runs in a driver forked by its fork server: the same output and exit
    code, the run record of another process, its timeline from the command's start."""
    _start("--workers", "2")
    assert (kept_dir / "driver.sock").exists()
    assert stat.S_IMODE((kept_dir / "driver.sock").stat().st_mode) == 0o600
    study = _slow_study(tmp_path / "a", n_order=2, seconds=0.0)
    store = tmp_path / "s.zarr"
    t0 = time.time()
    p = _popen("run", str(study), "--store", str(store))
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert "| Quantity | mean |" in out and "report: " in out and "on the kept local cluster" in err
    rec = _last_run(store, "slow")
    assert rec["pid"] != p.pid  # the forked driver's
    assert t0 - 0.5 <= rec["process_start"] <= t0 + 1.0  # the command's start, not the fork's
    a = json.loads(run_cli("analyze", "--store", str(store), "--study", "slow", "--format", "json").stdout)
    assert a["y"]["mean"] == pytest.approx(2.0, abs=1e-10)

    # errors keep their exit code and one line
    bad = tmp_path / "bad.toml"
    bad.write_text(study.read_text().replace("orders = [2]", "orders = [two]"))
    p = _popen("run", str(bad), "--store", str(tmp_path / "b.zarr"))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and str(bad) in err and err.strip().splitlines()[-1].startswith("lvuq: error:")
    assert not (tmp_path / "b.zarr").exists()

    # an environment bigger than a socket buffer still reaches the forked driver whole
    big = {f"LVUQ_TEST_BIG_{k}": "x" * 100_000 for k in range(4)}
    p = _popen("run", str(_slow_study(tmp_path / "d", 1, 0.0)), "--store", str(tmp_path / "d.zarr"),
               "--no-analysis", env=big)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert _last_run(tmp_path / "d.zarr", "slow")["pid"] != p.pid

    # LVUQ_NO_FORK_SERVER=1: the command is the driver itself (still on the kept cluster)
    p = _popen("run", str(_slow_study(tmp_path / "c", 1, 0.0)), "--store", str(tmp_path / "c.zarr"),
               "--no-analysis", env={"LVUQ_NO_FORK_SERVER": "1"})
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert _last_run(tmp_path / "c.zarr", "slow")["pid"] == p.pid and "on the kept local cluster" in err


def _wait_for_running_driver(store: Path, timeout: float = 120.0) -> int:
    """The pid of the driver of the store's study once some of its samples are done."""
    from lvuq.sweep.store import read_status

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if (read_status(store, "slow") == 2).sum() >= 2:
                return int(_last_run(store, "slow")["pid"])
        except Exception:  # noqa: BLE001 - the store is being made
            pass
        time.sleep(0.1)
    raise AssertionError("the study did not start")


def test_ctrl_c_and_kill_reach_the_forked_driver(kept_dir, tmp_path):
    """SIGINT to the command stops its forked driver as it would stop the command itself (exit 130, then
    the same command resumes); SIGKILL of the command kills the forked driver too."""
    _start("--workers", "2")
    study = _slow_study(tmp_path / "a", n_order=6, seconds=0.25)  # 56 samples, about 7 s on 2 workers
    store = tmp_path / "s.zarr"
    p = _popen("run", str(study), "--store", str(store), "--no-analysis")
    driver = _wait_for_running_driver(store)
    assert driver != p.pid
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "interrupted" in err, err
    assert _gone(driver)

    p = _popen("run", str(study), "--store", str(store), "--no-analysis")
    driver = _wait_for_running_driver(store)
    p.kill()
    p.wait(timeout=30)
    assert _gone(driver, timeout=20)  # the command killed: its driver too

    p = _popen("run", str(study), "--store", str(store))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    r = store_rows(store, "slow")
    assert np.all(r["status"] == 2)
    np.testing.assert_allclose(r["y"][:, 0], r["x"][:, 0] + 2 * r["x"][:, 1], rtol=1e-14)

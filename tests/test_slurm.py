"""Studies on a real SLURM cluster on this machine (tests/slurmcluster.py), through
`lvuq run --cluster slurm --cluster-config FILE` as a user runs it.

Every worker is a SLURM job started by slurmd; scheduler, workers and client speak
TLS (the default of ``[slurm] security``) on 127.0.0.1.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import SOLVE_RTOL, call_counts, ishigami_y, run_cli, store_rows, write_study
from slurmcluster import cluster_file, driver_env

#: Dask's wait before it gives a lost worker's job up and submits a new one (default 15 s): 1 s here,
#: so that replacements come within the test's time.
FAST_REPLACEMENT = {"DASK_DISTRIBUTED__DEPLOY__LOST_WORKER_TIMEOUT": "1s"}

COMPARED = ("x", "y", "role", "role_index", "status", "attempts")


def _lvuq_run(slurm, study: Path, cfg: Path, *extra: str, env: dict | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "lvuq.cli", "run", str(study), "--store", str(study.parent / "store.zarr"),
           "--cluster", "slurm", "--cluster-config", str(cfg), *extra]
    return subprocess.Popen(cmd, cwd=study.parent, env=driver_env(slurm, **(env or {})), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _finish(proc: subprocess.Popen, timeout: float = 240) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"lvuq run did not finish in {timeout} s; stderr:\n{err[-3000:]}")
    return proc.returncode, out, err


def _all_ok_and_exact(store: Path, name: str) -> dict:
    rows = store_rows(store, name)
    assert np.all(rows["status"] == 2), rows["status"]  # ok, every one
    np.testing.assert_array_equal(rows["y"][:, 0], ishigami_y(rows["x"]))
    return rows


# ------------------------------------------------------------- the same study, locally and on SLURM
def test_slurm_study_equals_the_local_run_value_for_value(slurm_ishigami, tmp_path):
    run = slurm_ishigami
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.jobs, "no SLURM job ran the study"
    assert {j["Partition"] for j in run.jobs.values()} == {"lvuq"}
    local_store, local_report = tmp_path / "local.zarr", tmp_path / "report"
    res = run_cli("run", str(run.study), "--store", str(local_store), "--report-dir", str(local_report), timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    name = "ish-slurm"
    on_slurm = store_rows(run.store, name)
    local = store_rows(local_store, name)
    for key in COMPARED:
        np.testing.assert_array_equal(on_slurm[key], local[key], err_msg=key)
    assert np.all(on_slurm["status"] == 2) and on_slurm["x"].shape == (42, 3)
    # the analysis of the two stores: every number the same
    assert json.loads((run.report / "analysis.json").read_text()) == \
        json.loads((local_report / "analysis.json").read_text())
    # the SLURM samples were written by the SLURM jobs' workers, over TLS
    from lvuq.sweep.store import read_arrays

    writers = set(read_arrays(run.store, name, ["worker"])["worker"])
    assert writers and all(w.startswith("tls://127.0.0.1:") for w in writers), writers


_PER_RUN = [  # what differs between two clusters built from one cluster file
    (re.compile(r"tls://127\.0\.0\.1:\d+"), "tls://127.0.0.1:PORT"),  # the scheduler of that run
    (re.compile(r"--name \S+"), "--name NAME"),  # the worker's name
    (re.compile(r"(\.dask-jobqueue\.worker\.(?:ca_file|cert|key))\.\w+"), r"\1.RUN"),  # that run's credentials
]


def _per_run_parts_masked(script: str) -> str:
    for pattern, repl in _PER_RUN:
        script = pattern.sub(repl, script)
    return script


def test_printed_job_script_is_the_one_slurm_received(slurm_ishigami, slurm):
    run = slurm_ishigami
    assert run.returncode == 0, run.stderr[-3000:]
    printed = run_cli("cluster", "job-script", "--cluster-config", str(run.cluster_config))
    assert printed.returncode == 0, printed.stderr
    assert run.jobs
    for job in run.jobs:
        received = slurm.batch_script(job)
        assert received.startswith("#!") and "#SBATCH -p lvuq" in received
        # every line the same, the worker's command line but for the scheduler, name and credentials
        assert received.splitlines()[:-1] == printed.stdout.splitlines()[:-1]
        assert _per_run_parts_masked(received).splitlines() == _per_run_parts_masked(printed.stdout).splitlines()


# ------------------------------------------------------------------ workers that reach their lifetime
def test_workers_reaching_their_lifetime_are_replaced_and_no_sample_is_lost(slurm, tmp_path):
    # walltime 1 min, margin 52 s: each worker retires after 8 s (+- 1 s stagger); the two first
    # workers can do at most 2 x 9 s of the study's 20 s of work (40 samples x 0.5 s), so it cannot
    # finish without replacement jobs
    cfg = cluster_file(tmp_path, walltime="00:01:00", lifetime_margin=52)
    study = write_study(tmp_path, "ish-lifetime", model_opts='delay = 0.5\ncall_log = "calls"',
                        design="orders = [1]\noversampling = [3]\nvalidation = 12\nqmc = 16\nbatch = 2")
    before = set(slurm.jobs())
    code, out, err = _finish(_lvuq_run(slurm, study, cfg, "--no-analysis", env=FAST_REPLACEMENT))
    assert code == 0, err[-3000:]
    rows = _all_ok_and_exact(tmp_path / "store.zarr", "ish-lifetime")
    n = rows["x"].shape[0]
    assert n == 40
    assert "40 ok, 0 failed, 0 not done" in err
    counts = call_counts(tmp_path / "calls")
    assert sorted(counts) == list(range(n))  # every sample evaluated (a retiring worker's batch may run again)
    jobs = {j: f for j, f in slurm.jobs().items() if j not in before}
    for job in jobs:
        assert "--lifetime 8s --lifetime-stagger 1s" in slurm.batch_script(job)
    # 2 jobs at a time: more than 2 means retired workers' jobs were replaced; none hit the walltime
    assert len(jobs) > 2, {j: f["JobState"] for j, f in jobs.items()}
    assert not [j for j, f in jobs.items() if f["JobState"] == "TIMEOUT"]


# ------------------------------------------------------------------ scancel of one worker job
def _job_of(pid: int) -> int | None:
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    for item in env:
        if item.startswith(b"SLURM_JOB_ID="):
            return int(item.split(b"=", 1)[1])
    return None


def _listening_ports(pid: int) -> list[int]:
    psutil = pytest.importorskip("psutil")
    ports = sorted(c.laddr.port for c in psutil.Process(pid).net_connections(kind="tcp")
                   if c.status == psutil.CONN_LISTEN)
    assert ports, f"worker process {pid} listens nowhere"
    return ports


def _calls(folder: Path) -> list[tuple[int, int, int]]:
    """(sample, attempt, pid) of every evaluation in a call_log folder so far."""
    out = []
    for log in folder.glob("*.log") if folder.is_dir() else ():
        for line in log.read_text().splitlines():
            m = re.match(r"(\d+) attempt=(\d+) careful=\w+ pid=(\d+) ", line)
            if m:
                out.append(tuple(int(v) for v in m.groups()))
    return out


def test_scancel_of_a_worker_job_reschedules_its_samples(slurm, tmp_path):
    # batches of 4 samples x 1 s: a worker that starts a batch holds it for 4 s
    batch, delay = 4, 1.0
    cfg = cluster_file(tmp_path)
    study = write_study(tmp_path, "ish-scancel", model_opts=f'delay = {delay}\ncall_log = "calls"',
                        design=f"orders = [1]\noversampling = [2]\nvalidation = 4\nqmc = 8\nbatch = {batch}")
    proc = _lvuq_run(slurm, study, cfg, "--no-analysis", env=FAST_REPLACEMENT)
    victim = None
    try:
        deadline = time.monotonic() + 120
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            for sample, attempt, pid in _calls(tmp_path / "calls"):
                job = _job_of(pid)
                if sample % batch == 0 and attempt == 1 and job is not None:  # a batch just started on job
                    victim = (job, pid, _listening_ports(pid))
                    slurm.run("scancel", str(job))
                    break
            time.sleep(0.05)
    finally:
        code, out, err = _finish(proc)
    assert victim is not None, f"no worker job was seen starting a batch; stderr:\n{err[-3000:]}"
    job, pid, ports = victim
    assert code == 0, err[-3000:]
    assert slurm.jobs()[job]["JobState"] == "CANCELLED"
    rows = _all_ok_and_exact(tmp_path / "store.zarr", "ish-scancel")
    n = rows["x"].shape[0]
    assert f"{n} ok, 0 failed, 0 not done" in err
    from lvuq.sweep.store import read_arrays

    writer = read_arrays(tmp_path / "store.zarr", "ish-scancel", ["worker"])["worker"]
    by_victim = {i for i, w in enumerate(writer) if int(w.rsplit(":", 1)[1]) in ports}
    calls = _calls(tmp_path / "calls")
    started_by_victim = {s for s, _, p in calls if p == pid}
    others = {i: sum(1 for s, _, p in calls if s == i and p != pid) for i in range(n)}
    rescheduled = started_by_victim - by_victim
    assert rescheduled, "the cancelled job's batch was not cut short"
    # each sample evaluated by the other workers exactly once, unless the cancelled job finished it
    assert others == {i: 0 if i in by_victim else 1 for i in range(n)}


# ------------------------------------------------------------------ the LV model on SLURM workers
LV_STUDY = """\
[study]
name = "lv-slurm"
model = "lv"

[model]
mesh = "{mesh}"
element = "P1"
pressure = 2.0
base_spring = 1.0

[inputs.C]
distribution = "lognormal"
mean = 1.1
std = 0.165

[inputs.bff]
distribution = "normal"
mean = 6.6
std = 0.99

[design]
orders = [1]
oversampling = [1]
validation = 2
qmc = 2
"""


@pytest.mark.slow
def test_lv_coarse_study_on_slurm_equals_the_local_run(slurm, tmp_path):
    """Seven FE solves of the coarse LV on SLURM worker jobs and on a local cluster: the same QoIs."""
    from slurmcluster import ROOT

    study = tmp_path / "lv.toml"
    study.write_text(LV_STUDY.format(mesh=ROOT / "meshes" / "lv-coarse.msh"))
    code, out, err = _finish(_lvuq_run(slurm, study, cluster_file(tmp_path), "--no-analysis"), timeout=900)
    assert code == 0, err[-3000:]
    res = run_cli("run", str(study), "--store", str(tmp_path / "local.zarr"), "--no-analysis", timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    on_slurm, local = store_rows(tmp_path / "store.zarr", "lv-slurm"), store_rows(tmp_path / "local.zarr", "lv-slurm")
    assert on_slurm["x"].shape == (7, 2) and np.all(on_slurm["status"] == 2)
    for key in ("x", "role", "role_index", "status"):
        np.testing.assert_array_equal(on_slurm[key], local[key], err_msg=key)
    # each worker starts a solve from its previous solution (warm starts): the QoIs of two runs agree to
    # SOLVE_RTOL (helpers), not bit for bit
    np.testing.assert_allclose(on_slurm["y"], local["y"], rtol=SOLVE_RTOL, atol=0)

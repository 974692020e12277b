"""The kept local cluster's own process (``python -m lvuq.cli.keptserver``, started by
:func:`lvuq.workflow.keptcluster.start`): the cluster, its state files, the fork server of ``lvuq run``'s
drivers (:mod:`lvuq.cli.forkserver`), until SIGTERM or an idle timeout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from lvuq.workflow.keptcluster import (CLIENT_CONFIG, CREDENTIALS, DEFAULT_IDLE_TIMEOUT, SCHEDULER, SERVER_MODULE,
                                       SOCKET, STATE, KeptCluster, read_state, remove_state, write_atomic)

__all__ = ["serve"]


def _write_credentials(folder: Path, security) -> None:
    """The client's side of the cluster's temporary TLS credentials, and a cluster file naming them."""
    for name, attribute in CREDENTIALS.items():
        write_atomic(folder / name, getattr(security, attribute))
    write_atomic(folder / CLIENT_CONFIG,
                 "# the kept cluster's client credentials (written by lvuq cluster start; removed when it stops)\n"
                 "[security]\n" + "".join(f"{attribute} = {json.dumps(str(folder / name))}\n"
                                          for name, attribute in CREDENTIALS.items()))


def _prime() -> str:
    """First task on each worker: import the LV model's and the analysis's modules, draw a first figure."""
    import lvuq.models.lv  # noqa: F401
    from lvuq.workflow.run import prefetch_analysis

    prefetch_analysis()
    return "primed"


def serve(argv: list[str] | None = None) -> int:
    """The kept cluster's process: start it, write its state, run until SIGTERM or idle, clean up."""
    import argparse
    import threading

    ap = argparse.ArgumentParser(prog=f"python -m {SERVER_MODULE}")
    ap.add_argument("--dir", required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads-per-worker", type=int, default=1)
    ap.add_argument("--idle-timeout", type=float, default=DEFAULT_IDLE_TIMEOUT)
    ap.add_argument("--dashboard-address", default=None)
    ap.add_argument("--tls", action="store_true")
    args = ap.parse_args(argv)
    folder = Path(args.dir)
    stopping = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, lambda *_: stopping.set())

    import lvuq
    from distributed import Client
    from distributed.security import Security

    from lvuq.models.workerenv import BLAS_ENV
    from lvuq.sweep.clusters import local_cluster
    from lvuq.sweep.security import DEFAULT_DASHBOARD
    from lvuq.sweep.slurm import close_cluster

    from lvuq.workflow.run import preload_report_on_workers

    os.environ.update(BLAS_ENV)  # the fork server's too
    preload_report_on_workers()
    forks = _start_fork_server(folder)  # its imports overlap the cluster's start
    security = Security.temporary() if args.tls else None  # kept: the clients' side is written out below
    lc = local_cluster(args.workers, args.threads_per_worker, args.dashboard_address or DEFAULT_DASHBOARD, security)
    try:
        client = Client(lc)
        client.wait_for_workers(args.workers, timeout=120)
        try:
            client.run(_prime)
        except Exception as exc:  # noqa: BLE001 - priming is an optimisation; the samples report real errors
            print(f"workers not primed: {type(exc).__name__}: {exc}", flush=True)
        if security is not None:
            _write_credentials(folder, security)
        _wait_for_fork_server(folder, forks)
        client.write_scheduler_file(str(folder / SCHEDULER))
        os.chmod(folder / SCHEDULER, 0o600)
        baseline = len(lc.scheduler.clients)
        client.close()  # the daemon holds no client: a user's client is what makes the cluster busy
        state = KeptCluster(pid=os.getpid(), address=lc.scheduler_address, workers=args.workers,
                            threads_per_worker=args.threads_per_worker,
                            idle_timeout=args.idle_timeout if args.idle_timeout > 0 else None, started=time.time(),
                            dashboard=str(lc.dashboard_link or ""), lvuq=lvuq.__version__, folder=str(folder),
                            tls=security is not None)
        write_atomic(folder / STATE, json.dumps(asdict(state), indent=1) + "\n")
        print(f"kept cluster ready: {state.workers} workers at {state.address}", flush=True)
        _wait(lc.scheduler, stopping, state.idle_timeout, baseline - 1)
        reason = "stopped" if stopping.is_set() else f"idle for {state.idle_timeout:.0f} s"
        print(f"kept cluster ending: {reason}", flush=True)
    finally:
        mine = read_state(folder)
        if mine is None or mine.pid == os.getpid():  # never the files of a newer kept cluster in the folder
            remove_state(folder)
        if forks.poll() is None:
            forks.terminate()
        close_cluster(lc)
    return 0


def _start_fork_server(folder: Path) -> subprocess.Popen:
    """The fork server of ``lvuq run``'s drivers (:mod:`lvuq.cli.forkserver`), a child of this process that
    ends with it; its output goes to the cluster's log."""
    env = dict(os.environ, DASK_LOGGING__DISTRIBUTED="warning")
    return subprocess.Popen([sys.executable, "-m", "lvuq.cli.forkserver", "--dir", str(folder), "--parent",
                             str(os.getpid())], stdin=subprocess.DEVNULL, stdout=sys.stdout, stderr=sys.stderr,
                            env=env, cwd="/")


def _wait_for_fork_server(folder: Path, forks: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until the fork server listens (its socket exists) or has ended; ``lvuq run`` works either way."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and forks.poll() is None and not (folder / SOCKET).exists():
        time.sleep(0.02)


def _wait(scheduler, stopping, idle_timeout: float | None, own_clients: int) -> None:
    """Until ``stopping`` is set, the scheduler closes, or nothing happened for ``idle_timeout`` s: no task
    transition and no client connected (other than ``own_clients``)."""
    last, since = None, time.monotonic()
    while not stopping.wait(1.0):
        if str(getattr(scheduler, "status", "")).endswith("closed"):
            return
        mark = (scheduler.transition_counter, len(scheduler.clients) - own_clients)
        if mark != last or mark[1] > 0:
            last, since = mark, time.monotonic()
        elif idle_timeout is not None and time.monotonic() - since > idle_timeout:
            return


if __name__ == "__main__":
    sys.exit(serve())

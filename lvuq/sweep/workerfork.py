"""Worker processes of local clusters forked from a process that has imported what they need.

Dask starts the worker processes of a :class:`distributed.LocalCluster` by
``multiprocessing``; lvuq's local clusters use its ``forkserver`` method,
with :mod:`lvuq.sweep.workerimports` preloaded in the fork server (and
what a workflow adds with :func:`also_preload`, e.g. the analysis and the
report's figures, :mod:`lvuq.workflow.workerimports`). The server
is started by :func:`start` as early as possible - ``lvuq run`` does so
before it reads the study - so that it imports while the driver checks the
study and starts the scheduler, and each worker then begins with Dask,
numpy, the solver, the analysis and matplotlib loaded, instead of every
worker importing them anew on the same cores.

The fork server is a fresh interpreter, not a fork of the driver (whose
threads make ``fork`` unsafe); it ends with the process that started it. A
forked worker gets the environment and the working folder of the process
that starts the cluster at that time (:func:`worker_env`), as a spawned one
would; what the preloaded modules read from the environment when they were
imported (numba's and MKL's settings) is that of the fork server's start.
``LVUQ_WORKER_FORK=0`` spawns the workers instead, each importing anew.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time

__all__ = ["CWD_VARIABLE", "METHOD", "PRELOAD", "REPORT_PRELOAD", "SAFE_PATH_MARK", "also_preload", "enabled", "forking", "forks_for",
           "preloads", "start", "start_for", "started_at", "stop", "worker_env"]

log = logging.getLogger(__name__)

#: the multiprocessing start method of lvuq's local clusters
METHOD = "forkserver"
#: the module the fork server imports before it forks workers
PRELOAD = "lvuq.sweep.workerimports"
#: what it also imports for a run that analyses: the analysis and the report's figures
REPORT_PRELOAD = "lvuq.workflow.workerimports"
#: the working folder a forked worker moves to (:func:`lvuq.sweep.workerstart.dask_setup`)
CWD_VARIABLE = "LVUQ_WORKER_CWD"
#: set while the fork server starts: whether its PYTHONSAFEPATH was set by :func:`start` ("unset") or before
SAFE_PATH_MARK = "LVUQ_FORKSERVER_SAFE_PATH"

_lock = threading.Lock()
_started = False
_forked = False  # whether a cluster has asked the server for workers (forking)
_started_at: float | None = None  # unix time of the server's start
_preloads = [PRELOAD]


def also_preload(module: str) -> None:
    """Have the fork server import ``module`` too (after :data:`PRELOAD`), if it has not started yet; a
    module whose import fails must not raise (see :mod:`lvuq.sweep.workerimports`)."""
    with _lock:
        if module not in _preloads and not _started:
            _preloads.append(module)


def _ensure_running_safe_path(forkserver) -> None:
    """Start the server (``python -c ...``) with ``PYTHONSAFEPATH=1``, so that it does not import a module of
    the current folder that shadows one it preloads (``python -c`` puts the folder first on ``sys.path``;
    workers get this process's ``sys.path``); :mod:`lvuq.sweep.workerimports` removes the setting from the
    server's environment again, so that the workers' commands do not inherit it."""
    saved = os.environ.get("PYTHONSAFEPATH")
    os.environ["PYTHONSAFEPATH"] = "1"
    os.environ[SAFE_PATH_MARK] = "keep" if saved is not None else "unset"
    try:
        forkserver.ensure_running()
    finally:
        os.environ.pop(SAFE_PATH_MARK, None)
        if saved is None:
            os.environ.pop("PYTHONSAFEPATH", None)
        else:
            os.environ["PYTHONSAFEPATH"] = saved


def preloads() -> list[str]:
    """The modules the fork server imports (imported, once it has started)."""
    with _lock:
        return list(_preloads)


def enabled() -> bool:
    """Whether lvuq's local clusters fork their workers (``LVUQ_WORKER_FORK=0`` spawns them, as Dask does)."""
    return os.environ.get("LVUQ_WORKER_FORK", "1") != "0"


def worker_env(extra: dict[str, str]) -> dict[str, str]:
    """The environment of a forked worker: this process's as it is now (the fork server's is the one it had
    when the server started), its working folder, and ``extra``."""
    return {**os.environ, CWD_VARIABLE: os.getcwd(), **extra}


def start() -> bool:
    """Start this process's fork server with the workers' imports preloaded (once; later calls return at
    once). False where it cannot start (the workers are then spawned as Dask does by default)."""
    global _started, _started_at
    with _lock:
        if _started:
            return True
        began = time.time()
        try:
            from multiprocessing import forkserver

            multiprocessing.set_forkserver_preload(list(_preloads))
            _ensure_running_safe_path(forkserver)  # returns at once: the server imports in its own process
        except Exception as exc:  # noqa: BLE001 - e.g. no fork on this platform
            log.debug("no fork server for the workers (%s: %s)", type(exc).__name__, exc)
            return False
        _started, _started_at = True, began
        return True


def started_at() -> float | None:
    """When this process started its fork server (unix time), or None if it has not."""
    return _started_at


def forks_for(cluster: str, scheduler: str | None = None, scheduler_file: str | None = None) -> bool:
    """Whether these cluster options make a local cluster of this process's own whose workers fork."""
    return cluster == "local" and not (scheduler or scheduler_file) and enabled()


def start_for(cluster: str, scheduler: str | None = None, scheduler_file: str | None = None,
              also: tuple[str, ...] = ()) -> bool:
    """:func:`start` (the modules ``also`` preloaded too, :func:`also_preload`) when these cluster options make
    a local cluster of this process's own and forking is :func:`enabled`, so that the server imports while
    the caller goes on; whether it runs."""
    if forks_for(cluster, scheduler, scheduler_file):
        for module in also:
            also_preload(module)
        return start()
    return False


def forking() -> None:
    """A local cluster is about to fork its workers from the server: :func:`stop` then lets the server end by
    itself (its workers' CPU counted), and Dask need not import its own preload list (pandas among it) into
    this process to set it - the server runs with lvuq's (a private flag of ``distributed.utils``; if it is
    gone, Dask only does that work again). Called where distributed is imported anyway."""
    global _forked
    _forked = True
    import distributed.utils

    if _started and hasattr(distributed.utils, "_forkserver_preload_set"):
        distributed.utils._forkserver_preload_set = True


def stop(timeout: float = 5.0) -> bool:
    """End this process's fork server (if it started one) and wait for it, up to ``timeout`` seconds: its CPU
    time and memory, and its workers', then count as this process's children (``getrusage``, ``time -v``).
    The server ends at once, without module teardown (:mod:`lvuq.sweep.workerimports`); one that forked no
    worker (the command stopped before its cluster, e.g. at a bad study file) may still be importing, and is
    killed instead of waited for. True if it ended."""
    import signal
    import time

    with _lock:
        if not _started:
            return False
        from multiprocessing import forkserver

        server = forkserver._forkserver  # the module's server object (private): its pid and "alive" pipe
        pid, alive = getattr(server, "_forkserver_pid", None), getattr(server, "_forkserver_alive_fd", None)
        if pid is None or alive is None:
            return False
        try:
            os.close(alive)  # the server sees EOF and exits
        except OSError:
            pass
        server._forkserver_alive_fd = server._forkserver_pid = server._forkserver_address = None
        if not _forked:
            try:
                os.kill(pid, signal.SIGKILL)  # no workers to account for; its preload may take a second more
            except OSError:
                pass
        deadline = time.monotonic() + timeout
        while True:
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                return True
            if done:
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)

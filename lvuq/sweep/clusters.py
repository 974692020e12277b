"""Where a study's tasks run: a local cluster, an existing scheduler, or SLURM.

lvuq uses Dask's own machinery for scale-out and nothing home-made:

- ``local``: a :class:`distributed.LocalCluster` of worker *processes* with
  one thread each and BLAS threads pinned to one (the default, 2 workers),
  which end at once when closed (:mod:`lvuq.sweep.workerstart`);
- an existing scheduler: ``--scheduler tcp://host:8786`` or
  ``--scheduler-file scheduler.json`` (a cluster started by hand with
  ``dask scheduler --scheduler-file`` and ``dask worker --scheduler-file``);
- ``slurm``: :class:`dask_jobqueue.SLURMCluster` configured by the ``[slurm]``
  table of a cluster file (queue, account, walltime, cores, memory, ...);
  workers get ``--lifetime`` shorter than the walltime so that they retire
  (their tasks move elsewhere) before SLURM kills the job, and the cluster
  adapts to keep the requested number of jobs.

Security (:mod:`lvuq.sweep.security`): a local cluster binds every socket to
loopback and its dashboard too unless ``dashboard_address`` (``--dashboard-address``
or ``[dashboard] address`` of a cluster file) exposes it, and uses TLS with
``[local] security = true`` (for machines shared with other users); a SLURM cluster uses
TLS with temporary credentials (``[slurm] security = true``, the default) and
keeps its dashboard on loopback; an existing scheduler is reached over TLS when
its address is ``tls://``, with the ``[security]`` table of the cluster file.

After connecting, :func:`check_versions` compares the lvuq, dask and
distributed versions of the client with those of every worker.
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lvuq.errors import InputError, LvuqError
from lvuq.sweep.clusterfile import (ClusterFile, SlurmOptions, load_cluster_config, load_cluster_file,
                                    walltime_seconds)
from lvuq.sweep.security import (
    DEFAULT_DASHBOARD,
    LOOPBACK,
    BoundDashboardLink,
    bound_dashboard,
    ClusterConfigError,
    explain_connect_error,
    is_loopback,
    parse_dashboard_address,
    scheduler_address_of,
)
from lvuq.sweep import workerfork
from lvuq.sweep.slurm import close_cluster, job_script, slurm_cluster
from lvuq.models.workerenv import BLAS_ENV

__all__ = [
    "BLAS_ENV",
    "DEFAULT_DASHBOARD",
    "ClusterConfigError",
    "ClusterFile",
    "ClusterHandle",
    "PendingCluster",
    "SlurmOptions",
    "bound_dashboard",
    "check_options",
    "check_versions",
    "close_cluster",
    "connect",
    "connect_soon",
    "job_script",
    "load_cluster_config",
    "load_cluster_file",
    "local_cluster",
    "slurm_cluster",
    "walltime_seconds",
]

log = logging.getLogger(__name__)


def _local_cluster_class():
    from distributed import LocalCluster

    return type("LvuqLocalCluster", (BoundDashboardLink, LocalCluster), {"__module__": __name__})


def local_cluster(workers: int = 2, threads_per_worker: int = 1, dashboard_address: str = DEFAULT_DASHBOARD,
                  security=None):
    """The local cluster lvuq starts (``lvuq run``'s own, and the kept one of ``lvuq cluster start``): worker
    processes with BLAS threads pinned to one, sockets on loopback, workers that end at once when closed
    (:mod:`lvuq.sweep.workerstart`); ``security``: True (temporary TLS credentials) or a
    :class:`distributed.Security`."""
    import dask

    os.environ.update(BLAS_ENV)  # inherited by the worker processes, whatever the spawn method
    tls = {"security": security} if security else {}
    env = dict(BLAS_ENV)
    method = "spawn"
    if workerfork.enabled() and workerfork.start():
        workerfork.forking()
        method = workerfork.METHOD
        env = workerfork.worker_env(env)  # this process's environment and folder now, not the fork server's
    profile = os.environ.get("LVUQ_WORKER_PROFILE", "0") == "1"  # Dask's statistical profiler: off unless asked
    settings = (("distributed.worker.multiprocessing-method", method), ("distributed.worker.profile.enabled", profile))
    with dask.config.set(dict(settings)):
        return _local_cluster_class()(n_workers=workers, threads_per_worker=threads_per_worker, processes=True,
                                      host=LOOPBACK, dashboard_address=dashboard_address, env=env,
                                      preload=["lvuq.sweep.workerstart"], worker_class=_nanny_class(settings),
                                      **tls)


@functools.lru_cache(maxsize=None)
def _nanny_class(settings: tuple):
    """Dask's :class:`distributed.Nanny` that starts its worker process - the first and every later one (a
    worker that died, e.g. killed for its memory, or ``client.restart``) - with the Dask ``settings`` of
    :func:`local_cluster` (its start method, the profiler): Dask reads them each time a worker starts, and
    lvuq sets them only while its cluster starts."""
    import dask
    from distributed import Nanny

    async def instantiate(self):
        with dask.config.set(dict(settings)):
            return await Nanny.instantiate(self)

    return type("LvuqNanny", (Nanny,), {"instantiate": instantiate, "__module__": __name__,
                                        "__doc__": _nanny_class.__doc__})


@dataclass
class ClusterHandle:
    """A connected client and, when lvuq started it, the cluster it owns."""

    client: Any
    cluster: Any = None
    kind: str = "local"

    @property
    def dashboard_link(self) -> str:
        try:
            return str(self.client.dashboard_link)
        except Exception:  # noqa: BLE001 - the dashboard is optional
            return ""

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                close_cluster(self.cluster)


def check_options(*, scheduler: str | None = None, scheduler_file: str | None = None, cluster: str = "local",
                  workers: int = 2, threads_per_worker: int = 1, cluster_config: str | None = None,
                  dashboard_address: str | None = None) -> ClusterFile | None:
    """Refuse bad cluster options (InputError, one line) before anything is written or started.

    Returns the cluster file read (None without ``cluster_config``).
    """
    if scheduler and scheduler_file:
        raise InputError("give --scheduler or --scheduler-file, not both")
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if threads_per_worker < 1:
        raise InputError(f"--threads-per-worker must be >= 1, got {threads_per_worker}")
    if scheduler_file and not Path(scheduler_file).is_file():
        raise InputError(f"--scheduler-file: file not found: {scheduler_file}")
    if dashboard_address is not None:
        parse_dashboard_address(dashboard_address, "--dashboard-address")
    cfg = load_cluster_file(Path(cluster_config)) if cluster_config else None
    if scheduler or scheduler_file:
        where = "--scheduler" if scheduler else "--scheduler-file"
        if dashboard_address is not None or (cfg and cfg.dashboard):
            raise ClusterConfigError(f"a dashboard address is for clusters lvuq starts; the dashboard of the "
                                     f"scheduler of {where} is set where it is started (dask scheduler --dashboard-address)")
        address = scheduler_address_of(scheduler, scheduler_file)
        security = cfg.security if cfg else None
        if address.startswith("tls://") and security is None and not _configured_tls():
            raise ClusterConfigError(f"{where}: the scheduler {address} uses TLS: give its credentials in a "
                                     "[security] section (tls_ca_file, tls_client_cert, tls_client_key) "
                                     "of --cluster-config FILE")
        if cfg is not None and cfg.local_security:
            raise ClusterConfigError(f"{cfg.path}: [local] is for the local cluster, not for {where}")
        if security is not None and security.require_encryption and not address.startswith("tls://"):
            raise ClusterConfigError(f"{cfg.path}: [security] requires encryption but {where} {address} is not "
                                     "a tls:// address (set security.require_encryption = false to allow it)")
        return cfg
    if cluster not in ("local", "slurm"):
        raise InputError(f"--cluster {cluster!r} is unknown; allowed: local, slurm")
    if cfg is not None and cfg.security is not None:
        raise ClusterConfigError(f"{cfg.path}: [security] is for --scheduler / --scheduler-file; a "
                                 + ("SLURM cluster makes its own credentials (slurm.security)" if cluster == "slurm"
                                    else "local cluster uses [local] security = true"))
    if cluster == "slurm" and not cluster_config:
        raise InputError("--cluster slurm needs --cluster-config FILE with a [slurm] table")
    if cluster == "local" and cfg is not None and cfg.slurm is not None:
        raise ClusterConfigError(f"{cfg.path} has a [slurm] table: add --cluster slurm to run on SLURM")
    if cluster == "slurm" and cfg is not None and cfg.local_security:
        raise ClusterConfigError(f"{cfg.path}: [local] is for the local cluster; a SLURM cluster uses slurm.security")
    return cfg


def _configured_tls() -> bool:
    """True when Dask's own configuration names a CA file (``distributed.comm.tls.ca-file``)."""
    import dask

    return bool(dask.config.get("distributed.comm.tls.ca-file", None))


def _warn_exposed(handle: ClusterHandle) -> None:
    bound = bound_dashboard(getattr(handle.cluster, "scheduler", None))
    if bound and not is_loopback(bound[0]):
        log.warning("the dashboard %s listens on %s, reachable from the network: whoever reaches it sees "
                    "task names, worker logs and paths", handle.dashboard_link, bound[0] or "every interface")


def connect(*, scheduler: str | None = None, scheduler_file: str | None = None,
            cluster: str = "local", workers: int = 2, threads_per_worker: int = 1,
            cluster_config: str | None = None, dashboard_address: str | None = None,
            check: bool = True, timeout: str = "20s") -> ClusterHandle:
    """Connect to (or start) the cluster a study runs on; see the module docstring.

    ``dashboard_address`` (``HOST:PORT``) overrides ``[dashboard] address`` of
    the cluster file for clusters lvuq starts; ``timeout`` bounds the wait for
    an existing scheduler.
    """
    workerfork.start_for(cluster, scheduler, scheduler_file)  # the workers' imports begin while distributed's do here
    from distributed import Client

    cfg = check_options(scheduler=scheduler, scheduler_file=scheduler_file, cluster=cluster, workers=workers,
                        threads_per_worker=threads_per_worker, cluster_config=cluster_config,
                        dashboard_address=dashboard_address)
    dashboard = dashboard_address or (cfg.dashboard if cfg else None) or DEFAULT_DASHBOARD
    if scheduler or scheduler_file:
        address = scheduler_address_of(scheduler, scheduler_file)
        security = cfg.security if cfg else None
        try:
            client = Client(scheduler, scheduler_file=scheduler_file, timeout=timeout,
                            security=security.to_dask() if security else None)
        except (OSError, TimeoutError, ValueError) as exc:
            raise explain_connect_error(exc, address, security, str(cfg.path) if cfg else None) from None
        handle = ClusterHandle(client, None, "external")
    elif cluster == "local":
        lc = local_cluster(workers, threads_per_worker, dashboard, security=bool(cfg and cfg.local_security))
        try:
            handle = ClusterHandle(Client(lc), lc, "local")
        except BaseException:
            close_cluster(lc)
            raise
    elif cluster == "slurm":
        opts = cfg.slurm or SlurmOptions()
        sc = slurm_cluster(opts, dashboard_address=dashboard)
        try:
            sc.adapt(minimum_jobs=opts.jobs, maximum_jobs=opts.jobs)
            handle = ClusterHandle(Client(sc), sc, "slurm")
        except BaseException:
            close_cluster(sc)
            raise
    else:  # pragma: no cover - check_options refused it
        raise InputError(f"--cluster {cluster!r} is unknown; allowed: local, slurm")
    _warn_exposed(handle)
    if check:
        try:
            check_versions(handle.client)
        except Exception:
            handle.close()
            raise
    return handle


def _versions() -> dict:
    import dask
    import distributed

    import lvuq

    return {"lvuq": lvuq.__version__, "dask": dask.__version__, "distributed": distributed.__version__}


def check_versions(client) -> None:
    """Refuse workers whose lvuq / dask / distributed versions differ from the client's."""
    mine = _versions()
    theirs = client.run(_versions) if client.scheduler_info().get("workers") else {}
    bad = [f"{addr}: {k} {v[k]} (client {mine[k]})"
           for addr, v in theirs.items() for k in mine if v.get(k) != mine[k]]
    if bad:
        raise LvuqError("version mismatch between client and workers: " + "; ".join(bad))


class PendingCluster:
    """A cluster being connected to (or started) in a background thread (:func:`connect_soon`).

    ``then(client)``, if given, runs in that thread once the client is
    connected and the caller has called :meth:`release` (its checks passed;
    e.g. the submission of the workers' warm-up); its result is :attr:`ready`.
    :meth:`handle` releases, waits and returns the :class:`ClusterHandle`
    (raising what :func:`connect` raised); :meth:`discard` closes it unused,
    ``then`` not run. ``started`` and ``connected`` are the unix times of the two ends.

    A SLURM cluster is started by :meth:`handle`, in the caller's thread:
    dask-jobqueue's scheduler sets signal handlers, which only the main
    thread may.
    """

    def __init__(self, then=None, **options):
        import threading
        import time

        self.started, self.connected, self.ready = time.time(), None, None
        self._handle, self._error = None, None
        self._go, self._cancelled, self._taken = threading.Event(), False, False

        def run():
            try:
                self._handle = connect(**options)
                self.connected = time.time()
                self._go.wait()
                if then is not None and not self._cancelled:
                    self.ready = then(self._handle.client)
            except BaseException as exc:  # noqa: BLE001 - re-raised by handle()
                self._error = exc

        self._run = run
        self._thread = None
        if options.get("cluster") != "slurm":
            self._thread = threading.Thread(target=run, name="lvuq-connect", daemon=True)
            self._thread.start()

    def release(self) -> None:
        """The caller's checks passed: ``then`` may run as soon as the cluster is there."""
        self._go.set()

    def handle(self) -> ClusterHandle:
        """The connected cluster (releases, and waits for it)."""
        self.release()
        if self._thread is None:  # started here (SLURM)
            import time

            self.started = time.time()
            self._run()
        else:
            self._thread.join()
        self._taken = True  # the caller closes it from now on
        if self._error is not None:
            if self._handle is not None:
                self._handle.close()
            raise self._error
        return self._handle

    def discard(self) -> None:
        """Close the cluster without using it (a failed check of the study); errors of the start are ignored.
        A no-op once :meth:`handle` gave it to the caller."""
        if self._taken or self._thread is None:  # given to the caller, or never started
            return
        self._cancelled = True
        self._go.set()
        self._thread.join()
        if self._handle is not None:
            self._handle.close()


def connect_soon(then=None, **options) -> PendingCluster:
    """:func:`connect` in a background thread, while the caller goes on (checks, store): a :class:`PendingCluster`.
    A local cluster's fork server is started here, in the caller's thread, before the thread starts."""
    workerfork.start_for(options.get("cluster", "local"), options.get("scheduler"), options.get("scheduler_file"))
    return PendingCluster(then, **options)

"""Where a study's tasks run: a local cluster, an existing scheduler, or SLURM.

lvuq uses Dask's own machinery for scale-out and nothing home-made:

- ``local``: a :class:`distributed.LocalCluster` of worker *processes* with
  one thread each and BLAS threads pinned to one (the default, 2 workers);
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

import contextlib
import logging
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lvuq.errors import InputError, LvuqError
from lvuq.sweep.security import (
    LOOPBACK,
    ClusterConfigError,
    SecurityOptions,
    dashboard_link,
    explain_connect_error,
    is_loopback,
    parse_dashboard_address,
    parse_security_table,
    scheduler_address_of,
)
from lvuq.tomlcheck import check_keys, get_table, load_toml

__all__ = [
    "BLAS_ENV",
    "DEFAULT_DASHBOARD",
    "ClusterConfigError",
    "ClusterFile",
    "ClusterHandle",
    "SlurmOptions",
    "bound_dashboard",
    "check_options",
    "check_versions",
    "close_cluster",
    "connect",
    "job_script",
    "load_cluster_config",
    "load_cluster_file",
    "slurm_cluster",
    "walltime_seconds",
]

log = logging.getLogger(__name__)

#: Environment of worker processes: one BLAS thread each (one task per core).
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: Dashboard of a cluster lvuq starts: loopback, any free port (the printed link says which).
DEFAULT_DASHBOARD = f"{LOOPBACK}:0"

#: Where temporary worker credentials of a SLURM cluster go (read by the jobs; files 0600).
DEFAULT_CREDENTIALS_DIR = "~/.cache/lvuq/tls"


@dataclass(frozen=True)
class SlurmOptions:
    """Options of a SLURM cluster (the ``[slurm]`` table of a cluster file).

    Attributes
    ----------
    queue, account
        SLURM partition and account (``#SBATCH -p``, ``-A``); empty = site default.
    walltime
        Job walltime ``HH:MM:SS``; workers retire ``lifetime_margin`` seconds before it.
    cores, processes, memory
        Per job: cores, Dask worker processes (one thread each is the lvuq
        default: ``cores == processes``) and memory (e.g. ``"8GB"``).
    jobs
        Number of jobs kept running (the cluster adapts to this).
    lifetime_margin
        Seconds between the worker's ``--lifetime`` and the walltime.
    local_directory, log_directory, python, interface
        Passed to dask-jobqueue as they are (empty = its defaults).
    job_extra_directives, job_script_prologue
        Extra ``#SBATCH`` lines and shell lines before the worker starts.
    security
        TLS between scheduler, workers and client with temporary credentials
        made for this cluster (default true); false leaves the scheduler open to
        anyone on the cluster network (a warning says so).
    shared_temp_directory
        Folder, seen by the compute nodes, where the workers' copy of the
        credentials is written while the cluster runs (files readable by the
        user only; default ``~/.cache/lvuq/tls``, created with mode 0700).
    """

    queue: str = ""
    account: str = ""
    walltime: str = "01:00:00"
    cores: int = 1
    processes: int = 1
    memory: str = "4GB"
    jobs: int = 2
    lifetime_margin: int = 300
    local_directory: str = ""
    log_directory: str = ""
    python: str = ""
    interface: str = ""
    job_extra_directives: list = field(default_factory=list)
    job_script_prologue: list = field(default_factory=list)
    security: bool = True
    shared_temp_directory: str = ""


def walltime_seconds(walltime: str) -> int:
    """Seconds of a SLURM walltime ``[D-]HH:MM:SS`` / ``HH:MM`` / ``MM``.

    >>> walltime_seconds("01:30:00"), walltime_seconds("1-00:00:00"), walltime_seconds("45")
    (5400, 86400, 2700)
    """
    days = 0
    text = walltime
    if "-" in text:
        d, text = text.split("-", 1)
        days = int(d)
    parts = [int(p) for p in text.split(":")]
    if len(parts) == 1:
        h, m, s = 0, parts[0], 0
    elif len(parts) == 2:
        h, m, s = parts[0], parts[1], 0
    elif len(parts) == 3:
        h, m, s = parts
    else:
        raise ValueError(walltime)
    return days * 86400 + h * 3600 + m * 60 + s


@dataclass(frozen=True)
class ClusterFile:
    """A cluster file (TOML): ``[slurm]``, ``[security]``, ``[dashboard]`` and ``[local]`` tables, all optional.

    Attributes
    ----------
    path
        The file.
    slurm
        The ``[slurm]`` table (:class:`SlurmOptions`), None when absent.
    security
        The ``[security]`` table (:class:`lvuq.sweep.security.SecurityOptions`):
        client credentials for an existing TLS scheduler; None when absent.
    dashboard
        ``[dashboard] address`` (``HOST:PORT``) of a cluster lvuq starts; None = loopback.
    local_security
        ``[local] security``: TLS with temporary credentials inside the local
        cluster too (default false: loopback keeps the network out, but not
        the other users of this machine).
    """

    path: Path
    slurm: SlurmOptions | None = None
    security: SecurityOptions | None = None
    dashboard: str | None = None
    local_security: bool = False


def load_cluster_file(path: Path) -> ClusterFile:
    """Read and check a whole cluster file; every bad key or value is a :class:`ClusterConfigError`."""
    path = Path(path)
    doc = load_toml(path, ClusterConfigError)
    check_keys(doc, ["slurm", "security", "dashboard", "local"], "", path, ClusterConfigError)
    slurm = _slurm_options(get_table(doc, "slurm", "", path, ClusterConfigError), path) if "slurm" in doc else None
    security = (parse_security_table(get_table(doc, "security", "", path, ClusterConfigError), path)
                if "security" in doc else None)
    dashboard = None
    if "dashboard" in doc:
        table = get_table(doc, "dashboard", "", path, ClusterConfigError)
        check_keys(table, ["address"], "dashboard", path, ClusterConfigError)
        if "address" in table:
            dashboard = parse_dashboard_address(table["address"], f"{path}: key 'dashboard.address' =")
    local = get_table(doc, "local", "", path, ClusterConfigError)
    check_keys(local, ["security"], "local", path, ClusterConfigError)
    local_security = local.get("security", False)
    if not isinstance(local_security, bool):
        raise ClusterConfigError(f"{path}: key 'local.security' = {local_security!r}: true or false")
    return ClusterFile(path, slurm, security, dashboard, local_security)


def load_cluster_config(path: Path) -> SlurmOptions:
    """The ``[slurm]`` table of a cluster file as :class:`SlurmOptions` (defaults when absent)."""
    return load_cluster_file(path).slurm or SlurmOptions()


def _slurm_options(table: dict, path: Path) -> SlurmOptions:
    allowed = [f.name for f in fields(SlurmOptions)]
    check_keys(table, allowed, "slurm", path, ClusterConfigError)
    defaults = SlurmOptions()
    values: dict[str, Any] = {}
    for f in fields(SlurmOptions):
        if f.name not in table:
            continue
        v = table[f.name]
        want = type(getattr(defaults, f.name))
        if want is int and (isinstance(v, bool) or not isinstance(v, int) or v < (0 if f.name == "lifetime_margin" else 1)):
            raise ClusterConfigError(f"{path}: key 'slurm.{f.name}' = {v!r}: a positive integer")
        if want is bool and not isinstance(v, bool):
            raise ClusterConfigError(f"{path}: key 'slurm.{f.name}' = {v!r}: true or false")
        if want is str and not isinstance(v, str):
            raise ClusterConfigError(f"{path}: key 'slurm.{f.name}' = {v!r}: a string")
        if want is list and (not isinstance(v, list) or not all(isinstance(x, str) for x in v)):
            raise ClusterConfigError(f"{path}: key 'slurm.{f.name}' = {v!r}: a list of strings")
        values[f.name] = v
    opts = SlurmOptions(**values)
    try:
        total = walltime_seconds(opts.walltime)
    except ValueError:
        raise ClusterConfigError(f"{path}: key 'slurm.walltime' = {opts.walltime!r}: use HH:MM:SS") from None
    if total <= opts.lifetime_margin:
        raise ClusterConfigError(
            f"{path}: key 'slurm.lifetime_margin' = {opts.lifetime_margin!r} must be below the walltime ({total} s)")
    if opts.processes > opts.cores:
        raise ClusterConfigError(f"{path}: key 'slurm.processes' = {opts.processes!r} exceeds slurm.cores = {opts.cores}")
    return opts


class _BoundDashboardLink:
    """Mixin for clusters whose scheduler runs in this process: the link names the bound address.

    Dask builds the link from the scheduler's host, which is wrong when the
    dashboard listens elsewhere (loopback next to a cluster-network scheduler,
    or every interface next to a loopback one).
    """

    @property
    def dashboard_link(self) -> str:
        bound = bound_dashboard(getattr(self, "scheduler", None))
        return dashboard_link(*bound) if bound else super().dashboard_link


def bound_dashboard(scheduler) -> tuple[str, int] | None:
    """``(host, port)`` the HTTP server of an in-process scheduler listens on, or None."""
    from distributed.comm.utils import get_tcp_server_addresses

    server = getattr(scheduler, "http_server", None)
    try:
        host, port = get_tcp_server_addresses(server)[0][:2]
    except Exception:  # noqa: BLE001 - not started, closed, or not in this process
        return None
    return str(host), int(port)


def _local_cluster_class():
    from distributed import LocalCluster

    return type("LvuqLocalCluster", (_BoundDashboardLink, LocalCluster), {"__module__": __name__})


def _credentials_dir(opts: SlurmOptions) -> str:
    """The folder for the workers' credential files, created private (0700) when lvuq makes it."""
    folder = Path(opts.shared_temp_directory or DEFAULT_CREDENTIALS_DIR).expanduser()
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise ClusterConfigError(f"slurm.shared_temp_directory {str(folder)!r}: cannot create it ({exc})") from None
    return str(folder)


def slurm_cluster(opts: SlurmOptions, *, dashboard_address: str | None = None, **kwargs):
    """A :class:`dask_jobqueue.SLURMCluster` for ``opts`` (no job submitted yet).

    Its scheduler runs in this process and listens on the cluster network,
    over TLS with temporary credentials unless ``opts.security`` is false; its
    dashboard listens on ``dashboard_address`` (default loopback, any free port).
    ``cluster.job_script()`` shows the job script; ``cluster.adapt(...)`` or
    ``cluster.scale(jobs=...)`` submits jobs. Close it with :func:`close_cluster`.
    """
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:  # pragma: no cover - depends on the install
        raise ClusterConfigError(
            "--cluster slurm needs dask-jobqueue: pip install 'lvuq[slurm]'") from None
    lifetime = walltime_seconds(opts.walltime) - opts.lifetime_margin
    stagger = min(120, max(lifetime // 20, 1))
    prologue = [f"export {k}={v}" for k, v in BLAS_ENV.items()] + list(opts.job_script_prologue)
    job_kwargs: dict[str, Any] = {
        "cores": opts.cores,
        "processes": opts.processes,
        "memory": opts.memory,
        "walltime": opts.walltime,
        "worker_extra_args": ["--lifetime", f"{lifetime}s", "--lifetime-stagger", f"{stagger}s"],
        "job_script_prologue": prologue,
        "job_extra_directives": list(opts.job_extra_directives),
        "job_name": "lvuq-worker",
        "scheduler_options": {"dashboard_address": dashboard_address or DEFAULT_DASHBOARD},
    }
    if opts.security:
        try:
            import cryptography  # noqa: F401 - Security.temporary needs it
        except ImportError:  # pragma: no cover - depends on the install
            raise ClusterConfigError("slurm.security = true needs the cryptography package: "
                                     "pip install 'lvuq[slurm]' (or set security = false)") from None
        job_kwargs.update(security=True, shared_temp_directory=_credentials_dir(opts))
    else:
        log.warning("slurm.security = false: the scheduler accepts plain-TCP clients from anyone who can reach "
                    "this machine, and they can run code as you")
    for key in ("queue", "account", "local_directory", "log_directory", "python", "interface"):
        value = getattr(opts, key)
        if value:
            job_kwargs[key] = value
    job_kwargs.update(kwargs)
    cls = type("LvuqSLURMCluster", (_BoundDashboardLink, SLURMCluster), {"__module__": __name__})
    return cls(**job_kwargs)


def close_cluster(cluster) -> None:
    """Close a cluster lvuq started, and delete the workers' credential files of a SLURM one at once."""
    try:
        cluster.close()
    finally:
        for key in ("ca_file", "cert", "key"):
            handle = getattr(cluster, f"_job_{key}", None)  # dask-jobqueue's NamedTemporaryFile
            if handle is not None:
                with contextlib.suppress(OSError):
                    handle.close()


def job_script(cluster_config: str | Path, *, dashboard_address: str | None = None) -> str:
    """The SLURM job script ``--cluster slurm --cluster-config FILE`` would submit; nothing is submitted.

    Building it starts the cluster's scheduler (its address is in the script);
    the scheduler is closed and its temporary credentials deleted before returning.
    """
    cfg = load_cluster_file(Path(cluster_config))
    if cfg.security is not None:
        raise ClusterConfigError(f"{cfg.path}: [security] is for --scheduler / --scheduler-file; "
                                 "a SLURM cluster makes its own credentials (slurm.security)")
    if dashboard_address:
        parse_dashboard_address(dashboard_address, "--dashboard-address")
    cluster = slurm_cluster(cfg.slurm or SlurmOptions(), dashboard_address=dashboard_address or cfg.dashboard)
    try:
        return cluster.job_script()
    finally:
        close_cluster(cluster)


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
        os.environ.update(BLAS_ENV)  # inherited by the worker processes, whatever the spawn method
        tls = {"security": True} if cfg is not None and cfg.local_security else {}
        lc = _local_cluster_class()(n_workers=workers, threads_per_worker=threads_per_worker, processes=True,
                                    host=LOOPBACK, dashboard_address=dashboard, env=dict(BLAS_ENV), **tls)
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

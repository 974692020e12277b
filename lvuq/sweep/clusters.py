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

After connecting, :func:`check_versions` compares the lvuq, dask and
distributed versions of the client with those of every worker.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lvuq.errors import InputError, LvuqError
from lvuq.tomlcheck import check_keys, load_toml

__all__ = [
    "BLAS_ENV",
    "ClusterHandle",
    "SlurmOptions",
    "check_options",
    "check_versions",
    "connect",
    "load_cluster_config",
    "slurm_cluster",
    "walltime_seconds",
]

log = logging.getLogger(__name__)

#: Environment of worker processes: one BLAS thread each (one task per core).
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class ClusterConfigError(InputError):
    """A bad cluster file or cluster option."""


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


def load_cluster_config(path: Path) -> SlurmOptions:
    """Read the ``[slurm]`` table of a cluster file (TOML) into :class:`SlurmOptions`."""
    path = Path(path)
    doc = load_toml(path, ClusterConfigError)
    check_keys(doc, ["slurm"], "", path, ClusterConfigError)
    table = doc.get("slurm", {})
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


def slurm_cluster(opts: SlurmOptions, **kwargs):
    """A :class:`dask_jobqueue.SLURMCluster` for ``opts`` (no job submitted yet).

    ``cluster.job_script()`` shows the job script; ``cluster.adapt(...)`` or
    ``cluster.scale(jobs=...)`` submits jobs.
    """
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:  # pragma: no cover - depends on the install
        raise ClusterConfigError(
            "--cluster slurm needs dask-jobqueue: pip install 'lvuq[slurm]'") from None
    lifetime = walltime_seconds(opts.walltime) - opts.lifetime_margin
    stagger = min(120, max(lifetime // 20, 1))
    prologue = [f"export {k}={v}" for k, v in BLAS_ENV.items()] + list(opts.job_script_prologue)
    job_kwargs: dict[str, Any] = dict(
        cores=opts.cores,
        processes=opts.processes,
        memory=opts.memory,
        walltime=opts.walltime,
        worker_extra_args=["--lifetime", f"{lifetime}s", "--lifetime-stagger", f"{stagger}s"],
        job_script_prologue=prologue,
        job_extra_directives=list(opts.job_extra_directives),
        job_name="lvuq-worker",
    )
    for key in ("queue", "account", "local_directory", "log_directory", "python", "interface"):
        value = getattr(opts, key)
        if value:
            job_kwargs[key] = value
    job_kwargs.update(kwargs)
    return SLURMCluster(**job_kwargs)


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
                self.cluster.close()


def check_options(*, scheduler: str | None = None, scheduler_file: str | None = None, cluster: str = "local",
                  workers: int = 2, threads_per_worker: int = 1, cluster_config: str | None = None) -> None:
    """Refuse bad cluster options (InputError, one line) before anything is written or started."""
    if scheduler and scheduler_file:
        raise InputError("give --scheduler or --scheduler-file, not both")
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if threads_per_worker < 1:
        raise InputError(f"--threads-per-worker must be >= 1, got {threads_per_worker}")
    if scheduler_file and not Path(scheduler_file).is_file():
        raise InputError(f"--scheduler-file: file not found: {scheduler_file}")
    if not (scheduler or scheduler_file):
        if cluster not in ("local", "slurm"):
            raise InputError(f"--cluster {cluster!r} is unknown; allowed: local, slurm")
        if cluster == "slurm":
            if not cluster_config:
                raise InputError("--cluster slurm needs --cluster-config FILE with a [slurm] table")
            load_cluster_config(Path(cluster_config))


def connect(*, scheduler: str | None = None, scheduler_file: str | None = None,
            cluster: str = "local", workers: int = 2, threads_per_worker: int = 1,
            cluster_config: str | None = None, check: bool = True) -> ClusterHandle:
    """Connect to (or start) the cluster a study runs on; see the module docstring."""
    from distributed import Client, LocalCluster

    check_options(scheduler=scheduler, scheduler_file=scheduler_file, cluster=cluster, workers=workers,
                  threads_per_worker=threads_per_worker, cluster_config=cluster_config)
    if scheduler or scheduler_file:
        try:
            client = Client(scheduler, scheduler_file=scheduler_file, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise LvuqError(f"cannot reach the Dask scheduler {scheduler or scheduler_file}: {exc}") from None
        handle = ClusterHandle(client, None, "external")
    elif cluster == "local":
        os.environ.update(BLAS_ENV)  # inherited by the worker processes, whatever the spawn method
        lc = LocalCluster(n_workers=workers, threads_per_worker=threads_per_worker, processes=True,
                          dashboard_address=":0", env=dict(BLAS_ENV))
        handle = ClusterHandle(Client(lc), lc, "local")
    elif cluster == "slurm":
        opts = load_cluster_config(Path(cluster_config))
        sc = slurm_cluster(opts)
        sc.adapt(minimum_jobs=opts.jobs, maximum_jobs=opts.jobs)
        handle = ClusterHandle(Client(sc), sc, "slurm")
    else:
        raise InputError(f"--cluster {cluster!r} is unknown; allowed: local, slurm")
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

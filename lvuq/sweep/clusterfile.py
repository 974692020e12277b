"""The cluster file (``--cluster-config FILE``): ``[slurm]``, ``[security]``, ``[dashboard]``, ``[local]``.

:func:`load_cluster_file` reads and checks it (every bad key or value is one
:class:`~lvuq.sweep.security.ClusterConfigError` line naming the file and the
key); :class:`SlurmOptions` holds the ``[slurm]`` table.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lvuq.sweep.security import ClusterConfigError, SecurityOptions, parse_dashboard_address, parse_security_table
from lvuq.tomlcheck import Key, check_keys, declare, get_table, load_toml

__all__ = ["ClusterFile", "SlurmOptions", "load_cluster_config", "load_cluster_file", "walltime_seconds"]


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


#: What each ``[slurm]`` key means (the key reference of the docs); the defaults are SlurmOptions'.
_SLURM_DOCS = {
    "queue": ("SLURM partition (#SBATCH -p); empty = the site's default", ""),
    "account": ("SLURM account (#SBATCH -A); empty = the site's default", ""),
    "walltime": ("job walltime [D-]HH:MM:SS; workers retire lifetime_margin seconds before it", ""),
    "cores": ("cores per job (>= 1)", ""),
    "processes": ("Dask worker processes per job, one thread each (<= cores)", ""),
    "memory": ("memory per job, e.g. \"32GB\"", ""),
    "jobs": ("jobs kept running (the cluster adapts to this)", ""),
    "lifetime_margin": ("seconds between the workers' --lifetime and the walltime (>= 0)", "s"),
    "local_directory": ("workers' local scratch folder, passed to dask-jobqueue (empty = its default)", ""),
    "log_directory": ("folder of the jobs' log files, passed to dask-jobqueue (empty = its default)", ""),
    "python": ("Python executable of the workers (empty = the driver's)", ""),
    "interface": ("network interface of scheduler and workers, e.g. \"ib0\" (empty = default)", ""),
    "job_extra_directives": ("extra #SBATCH lines (list of strings)", ""),
    "job_script_prologue": ("shell lines run before the worker starts, e.g. module loads (list of strings)", ""),
    "security": ("TLS with temporary credentials between scheduler, workers and client; false = plain TCP "
                 "(with a warning)", ""),
    "shared_temp_directory": ("folder seen by the compute nodes for the workers' copy of the credentials "
                              "(default ~/.cache/lvuq/tls)", ""),
}
_TYPES = {int: "integer", bool: "boolean", str: "string", list: "list"}


def _slurm_key(name: str) -> Key:
    default = getattr(SlurmOptions(), name)
    doc, units = _SLURM_DOCS.get(name, ("", ""))
    return Key(name, _TYPES[type(default)], doc, default, units)


SLURM_KEYS = declare("cluster", "slurm", [_slurm_key(f.name) for f in fields(SlurmOptions)])
TOP_KEYS = declare("cluster", "", [
    Key("slurm", "table", "a SLURM cluster started by lvuq run --cluster slurm (needs dask-jobqueue)"),
    Key("security", "table", "client credentials for an existing TLS scheduler (--scheduler tls://...)"),
    Key("dashboard", "table", "where the dashboard of a cluster lvuq starts listens"),
    Key("local", "table", "options of the local cluster (the default)"),
])
DASHBOARD_KEYS = declare("cluster", "dashboard", [
    Key("address", "string", "HOST:PORT of the dashboard, e.g. \"0.0.0.0:8787\" to expose it (with a warning); "
        "default: loopback, any free port"),
])
LOCAL_KEYS = declare("cluster", "local", [
    Key("security", "boolean", "TLS with temporary credentials inside the local cluster too (for shared machines)",
        False),
])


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
    check_keys(doc, [k.name for k in TOP_KEYS], "", path, ClusterConfigError)
    slurm = _slurm_options(get_table(doc, "slurm", "", path, ClusterConfigError), path) if "slurm" in doc else None
    security = (parse_security_table(get_table(doc, "security", "", path, ClusterConfigError), path)
                if "security" in doc else None)
    dashboard = None
    if "dashboard" in doc:
        table = get_table(doc, "dashboard", "", path, ClusterConfigError)
        check_keys(table, [k.name for k in DASHBOARD_KEYS], "dashboard", path, ClusterConfigError)
        if "address" in table:
            dashboard = parse_dashboard_address(table["address"], f"{path}: dashboard.address =")
    local = get_table(doc, "local", "", path, ClusterConfigError)
    check_keys(local, [k.name for k in LOCAL_KEYS], "local", path, ClusterConfigError)
    local_security = local.get("security", False)
    if not isinstance(local_security, bool):
        raise ClusterConfigError(f"{path}: local.security = {local_security!r}: true or false")
    return ClusterFile(path, slurm, security, dashboard, local_security)


def load_cluster_config(path: Path) -> SlurmOptions:
    """The ``[slurm]`` table of a cluster file as :class:`SlurmOptions` (defaults when absent)."""
    return load_cluster_file(path).slurm or SlurmOptions()


def _slurm_options(table: dict, path: Path) -> SlurmOptions:
    check_keys(table, [k.name for k in SLURM_KEYS], "slurm", path, ClusterConfigError)
    defaults = SlurmOptions()
    values: dict[str, Any] = {}
    for f in fields(SlurmOptions):
        if f.name not in table:
            continue
        v = table[f.name]
        want = type(getattr(defaults, f.name))
        if want is int and (isinstance(v, bool) or not isinstance(v, int) or v < (0 if f.name == "lifetime_margin" else 1)):
            raise ClusterConfigError(f"{path}: slurm.{f.name} = {v!r}: a positive integer")
        if want is bool and not isinstance(v, bool):
            raise ClusterConfigError(f"{path}: slurm.{f.name} = {v!r}: true or false")
        if want is str and not isinstance(v, str):
            raise ClusterConfigError(f"{path}: slurm.{f.name} = {v!r}: a string")
        if want is list and (not isinstance(v, list) or not all(isinstance(x, str) for x in v)):
            raise ClusterConfigError(f"{path}: slurm.{f.name} = {v!r}: a list of strings")
        values[f.name] = v
    opts = SlurmOptions(**values)
    try:
        total = walltime_seconds(opts.walltime)
    except ValueError:
        raise ClusterConfigError(f"{path}: slurm.walltime = {opts.walltime!r}: use HH:MM:SS") from None
    if total <= opts.lifetime_margin:
        raise ClusterConfigError(
            f"{path}: slurm.lifetime_margin = {opts.lifetime_margin!r}: must be below the walltime ({total} s)")
    if opts.processes > opts.cores:
        raise ClusterConfigError(f"{path}: slurm.processes = {opts.processes!r}: exceeds slurm.cores = {opts.cores}")
    return opts

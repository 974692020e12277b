"""A local cluster kept running between commands: ``lvuq cluster start`` / ``status`` / ``stop``.

A local cluster started by each ``lvuq run`` costs its start (0.7-0.8 s on
2 cores) and each worker's preparation of the model (mesh, FE space, fibers,
compiled kernels, linear-solver set-up) before the first sample, every time.
Many small studies (a scan, an adaptive design, a series of trials) pay it
once with a cluster kept running::

    lvuq cluster start            # 2 workers in the background, like lvuq run's own
    lvuq run study.toml           # uses it: the command names no other cluster
    lvuq cluster status           # JSON: address, workers, pid, log
    lvuq cluster stop

:func:`start` launches ``python -m lvuq.cli.keptserver`` as the leader of a
new process group, which runs a :class:`distributed.LocalCluster` with the same
settings as ``lvuq run``'s (worker processes with one BLAS thread, sockets on
loopback, the dashboard on loopback unless exposed, TLS with ``[local]
security = true``). Its workers keep what they prepared between studies
(:func:`lvuq.models.prepared`), so a second study of the same mesh starts at
its first sample. The process writes, in :func:`state_dir` (mode 0700): the
Dask scheduler file (``scheduler.json``, also usable as ``--scheduler-file``),
its state (``kept.json``, the mark that it is ready), its log (``cluster.log``)
and with TLS the client's credentials and a cluster file naming them
(``client.toml``, usable as ``--cluster-config``).

The cluster ends on :func:`stop` (SIGTERM), or by itself after
``idle_timeout`` seconds without a task or a client (default one hour), or
when its process is killed; a state left by a killed process is recognised
(its pid is gone) and removed.

``lvuq run`` (and ``lvuq calibrate``'s posterior check) use a running kept
cluster when the command names no cluster itself (none of ``--cluster``,
``--workers``, ``--threads-per-worker``, ``--scheduler``, ``--scheduler-file``,
``--cluster-config``, ``--dashboard-address``); ``--cluster local`` starts a
new cluster of its own as before.

Importing this module is cheap (no Dask): the CLI looks for a kept cluster
before anything heavy is imported.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from lvuq.errors import InputError, LvuqError

__all__ = ["CREDENTIALS", "KeptCluster", "SERVER_MODULE", "SOCKET", "parse_idle_timeout", "read_state",
           "remove_state", "running", "start", "state_dir", "status", "stop", "write_atomic"]

#: The environment variable naming the state folder (tests, or several kept clusters of one user).
DIR_ENV = "LVUQ_CLUSTER_DIR"
STATE, SCHEDULER, LOG, CLIENT_CONFIG = "kept.json", "scheduler.json", "cluster.log", "client.toml"
#: The fork server's socket (:mod:`lvuq.cli.forkserver`).
SOCKET = "driver.sock"
#: The files of the client's TLS credentials: what each holds (an attribute of :class:`distributed.Security`).
CREDENTIALS = {"ca.pem": "tls_ca_file", "client-cert.pem": "tls_client_cert", "client-key.pem": "tls_client_key"}
DEFAULT_IDLE_TIMEOUT = 3600.0
#: The kept cluster's process (``python -m SERVER_MODULE``).
SERVER_MODULE = "lvuq.cli.keptserver"


@dataclass
class KeptCluster:
    """What ``kept.json`` records of a running kept cluster."""

    pid: int
    address: str
    workers: int
    threads_per_worker: int
    idle_timeout: float | None
    started: float
    dashboard: str
    lvuq: str
    folder: str
    tls: bool = False

    @property
    def scheduler_file(self) -> str:
        return str(Path(self.folder) / SCHEDULER)

    @property
    def cluster_config(self) -> str | None:
        """The cluster file with the client's TLS credentials (None without TLS)."""
        return str(Path(self.folder) / CLIENT_CONFIG) if self.tls else None

    @property
    def log(self) -> str:
        return str(Path(self.folder) / LOG)

    def as_dict(self) -> dict:
        return {"running": True, **asdict(self), "scheduler_file": self.scheduler_file,
                "cluster_config": self.cluster_config, "log": self.log}


def state_dir(create: bool = True) -> Path:
    """``$LVUQ_CLUSTER_DIR``, else ``$XDG_RUNTIME_DIR/lvuq-cluster``, else ``<tmp>/lvuq-cluster-<uid>``.

    Created with mode 0700; a folder that another user owns or others may write is refused
    (its files say where to connect and, with TLS, hold the credentials).
    """
    env = os.environ.get(DIR_ENV)
    if env:
        folder = Path(env)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        folder = Path(os.environ["XDG_RUNTIME_DIR"]) / "lvuq-cluster"
    else:
        folder = Path(tempfile.gettempdir()) / f"lvuq-cluster-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
    if create:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    if folder.is_dir() and hasattr(os, "getuid"):
        st = folder.stat()
        if st.st_uid != os.getuid() or st.st_mode & 0o022:
            raise LvuqError(f"{folder}: the kept cluster's folder must be yours and not writable by others "
                            f"(owner uid {st.st_uid}, mode {oct(st.st_mode & 0o777)}); set {DIR_ENV} to another")
    return folder


def parse_idle_timeout(text: str | float | None) -> float | None:
    """``"1h"``, ``"30min"``, ``"90s"``, a number of seconds; ``"0"`` / ``"none"`` / ``"never"``: no timeout."""
    if text is None:
        return DEFAULT_IDLE_TIMEOUT
    if isinstance(text, str) and text.strip().lower() in ("0", "none", "never", "off"):
        return None
    from dask.utils import parse_timedelta

    try:
        seconds = float(parse_timedelta(text, default="s"))
    except (ValueError, KeyError, TypeError):
        raise InputError(f"--idle-timeout = {text!r}: give a duration such as 30min, 1h or 600 "
                         "(seconds), or never") from None
    if not seconds > 0:
        return None
    return seconds


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is a kept cluster's (its command line names this module)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process reusing the pid
        return False
    cmdline = Path(f"/proc/{pid}/cmdline")
    if cmdline.is_file():
        try:
            line = cmdline.read_bytes()
            return SERVER_MODULE.encode() in line or (b"lvuq." in line and b"kept" in line)  # an older lvuq's too
        except OSError:
            return False
    return True


def read_state(folder: Path) -> KeptCluster | None:
    """The state ``kept.json`` of ``folder`` (None: none, or unreadable)."""
    try:
        doc = json.loads((folder / STATE).read_text())
        return KeptCluster(**{k: doc[k] for k in KeptCluster.__dataclass_fields__ if k in doc})
    except (OSError, ValueError, TypeError):
        return None


def remove_state(folder: Path) -> None:
    """The files of a kept cluster in ``folder`` removed (those missing ignored)."""
    for name in (STATE, SCHEDULER, CLIENT_CONFIG, SOCKET, *CREDENTIALS):
        try:
            (folder / name).unlink()
        except FileNotFoundError:
            pass


def running(folder: Path | None = None) -> KeptCluster | None:
    """The kept cluster running for this user (its state), or None; a state whose process is gone is removed."""
    try:
        folder = folder or state_dir(create=False)
    except LvuqError:
        return None
    state = read_state(folder)
    if state is None:
        return None
    if not _alive(state.pid):
        remove_state(folder)
        return None
    return state


def status(folder: Path | None = None) -> dict:
    """``{"running": False}``, or the state of the running kept cluster with its workers counted now."""
    state = running(folder)
    if state is None:
        return {"running": False, "folder": str(folder or state_dir(create=False))}
    doc = state.as_dict()
    try:
        from distributed import Client

        from lvuq.sweep.clusterfile import load_cluster_file

        cfg = load_cluster_file(Path(state.cluster_config)) if state.cluster_config else None
        with Client(scheduler_file=state.scheduler_file, timeout="5s",
                    security=cfg.security.to_dask() if cfg and cfg.security else None) as client:
            doc["workers_connected"] = len(client.scheduler_info(n_workers=-1).get("workers", {}))
    except Exception as exc:  # noqa: BLE001 - status reports, never fails
        doc["workers_connected"] = None
        doc["error"] = f"{type(exc).__name__}: {exc}"
    return doc


def format_status(doc: dict, now: float | None = None) -> str:
    """The lines ``lvuq cluster status`` prints for a :func:`status` document.

    Examples
    --------
    >>> print(format_status({"running": False, "folder": "/tmp/lvuq-cluster-0"}))
    no kept cluster is running (state folder /tmp/lvuq-cluster-0)
    >>> doc = {"running": True, "pid": 41, "address": "tcp://127.0.0.1:40123", "workers": 2, "threads_per_worker": 1,
    ...        "idle_timeout": 3600.0, "started": 1000.0, "dashboard": "http://127.0.0.1:8787/status", "tls": False,
    ...        "lvuq": "0.1.0", "scheduler_file": "/k/scheduler.json", "log": "/k/cluster.log",
    ...        "workers_connected": 2}
    >>> print(format_status(doc, now=1300.0))
    kept cluster running at tcp://127.0.0.1:40123 (pid 41, lvuq 0.1.0), started 5 min ago
      workers         2 of 2 connected, 1 thread each
      stops           after 1 h without a task or a client
      dashboard       http://127.0.0.1:8787/status
      scheduler file  /k/scheduler.json
      log             /k/cluster.log
    """
    if not doc.get("running"):
        return f"no kept cluster is running (state folder {doc.get('folder', '?')})"
    now = time.time() if now is None else now
    threads = int(doc["threads_per_worker"])
    connected = doc.get("workers_connected")
    workers = (f"{connected} of {doc['workers']} connected" if connected is not None
               else f"{doc['workers']} started, not reachable now: {doc.get('error', 'unknown error')}")
    idle = doc.get("idle_timeout")
    rows = [("workers", f"{workers}, {threads} thread{'s' if threads != 1 else ''} each"),
            ("stops", f"after {_duration(idle)} without a task or a client" if idle else "with lvuq cluster stop"),
            ("dashboard", doc.get("dashboard") or "-"), ("scheduler file", doc["scheduler_file"]),
            ("log", doc["log"])]
    if doc.get("tls"):
        rows.append(("TLS", f"yes; client credentials in {doc.get('cluster_config')}"))
    head = (f"kept cluster running at {doc['address']} (pid {doc['pid']}, lvuq {doc.get('lvuq', '?')}), "
            f"started {_duration(max(0.0, now - float(doc['started'])))} ago")
    return "\n".join([head] + [f"  {k:<14}  {v}" for k, v in rows])


def _duration(seconds: float) -> str:
    """``42 s``, ``5 min``, ``1 h``, ``2.5 h``, ``3 d``."""
    for unit, size in (("d", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.0f} s"


def start(workers: int = 2, threads_per_worker: int = 1, idle_timeout: float | None = DEFAULT_IDLE_TIMEOUT,
          dashboard_address: str | None = None, local_security: bool = False, timeout: float = 120.0,
          folder: Path | None = None) -> KeptCluster:
    """Start a kept cluster in a new process group, detached from the terminal; returns its state once its
    workers are up.

    Refuses (InputError) when one is running already: stop it first, or use it.
    """
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if threads_per_worker < 1:
        raise InputError(f"--threads-per-worker must be >= 1, got {threads_per_worker}")
    folder = folder or state_dir()
    have = running(folder)
    if have is not None:
        raise InputError(f"a kept cluster is running already ({have.workers} workers at {have.address}, pid "
                         f"{have.pid}): use it, or lvuq cluster stop first")
    remove_state(folder)
    cmd = [sys.executable, "-m", SERVER_MODULE, "--dir", str(folder), "--workers", str(workers),
           "--threads-per-worker", str(threads_per_worker), "--idle-timeout", str(idle_timeout or 0)]
    if dashboard_address:
        cmd += ["--dashboard-address", dashboard_address]
    if local_security:
        cmd.append("--tls")
    from lvuq.models.workerenv import BLAS_ENV

    env = dict(os.environ, **BLAS_ENV)
    env.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
    with open(folder / LOG, "wb") as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, cwd="/")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = read_state(folder)
        if state is not None and state.pid == proc.pid:
            return state
        if proc.poll() is not None:
            raise LvuqError(f"the kept cluster did not start (exit {proc.returncode}): {_last_line(folder / LOG)}; "
                            f"log {folder / LOG}")
        time.sleep(0.05)
    _terminate(proc.pid, 10.0)
    raise LvuqError(f"the kept cluster did not start within {timeout:.0f} s; log {folder / LOG}")


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no log"
    return lines[-1].strip() if lines else "no output"


def _terminate(pid: int, timeout: float) -> bool:
    """SIGTERM to the kept cluster's process; if it is still there after ``timeout`` s, SIGKILL to the process
    group it leads (its workers and fork server too). True when it ended by itself."""
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return True
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    try:
        os.killpg(pid, signal.SIGKILL)  # the group it leads (start_new_session): its workers go too
    except (ProcessLookupError, PermissionError):
        pass
    return False


def stop(folder: Path | None = None, timeout: float = 30.0) -> KeptCluster | None:
    """Stop the kept cluster (its workers end with it); returns what was stopped, None if none ran."""
    folder = folder or state_dir(create=False)
    state = running(folder)
    if state is None:
        return None
    _terminate(state.pid, timeout)
    remove_state(folder)
    return state


def write_atomic(path: Path, text: str, mode: int = 0o600) -> None:
    """``text`` into ``path`` with ``mode``, through a temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)

"""``lvuq run`` on a kept local cluster, started in a fraction of the time: drivers forked from a process that
has imported them already.

A driver's own start - the interpreter, then numpy, zarr, Dask's client and
the design's inverse CDFs (scipy.special) - takes about 0.5 s of CPU on 2
cores, a fifth of a 20-sample study on a kept cluster. The kept cluster
(:mod:`lvuq.workflow.keptcluster`) therefore runs beside it a *fork server*:
a process that imports what a driver imports, starts no thread, and listens
on a Unix socket in the kept cluster's folder (``driver.sock``, mode 0600).

``lvuq run`` (the command, :func:`delegate`) then asks it for a driver
before importing anything heavy, when a kept cluster runs and the command
names no cluster (the rule of :func:`lvuq.cli.common.cluster_options`):

- it sends its arguments, working folder and environment, and its standard
  input, output and error (the file descriptors themselves, ``SCM_RIGHTS``);
- the server forks; the child takes them over and runs :func:`lvuq.cli.main`
  as this command would have - the same output, prompts, exit code, study
  lease and run record (its timeline starts when the command started);
- the command forwards SIGINT, SIGTERM and SIGHUP to the child (Ctrl-C stops
  the run as it would have) and exits with the child's exit code; if the
  command itself is killed, its socket closes and the child kills itself
  (SIGKILL), as a killed driver would have died.

Anything that goes wrong before the child runs (no server, a refused
connection, an old server) leaves the command to run as usual, in its own
process. ``LVUQ_NO_FORK_SERVER=1`` turns delegation off.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
from pathlib import Path

from lvuq.cli.common import CLUSTER_OPTIONS, quiet_distributed_for
from lvuq.workflow.keptcluster import SOCKET, running

__all__ = ["delegable", "delegate", "serve"]

#: The options that name where a command's tasks run, as spelled on the command line.
_CLUSTER_FLAGS = tuple("--" + name.replace("_", "-") for name in CLUSTER_OPTIONS)
_MAX_MESSAGE = 1 << 20


def delegable(argv: list[str]) -> bool:
    """Whether ``lvuq ARGV`` is an ``lvuq run`` that names no cluster (and asks for no help).

    >>> delegable(["-v", "run", "study.toml", "--store", "s.zarr"]), delegable(["run", "s.toml", "--workers", "1"])
    (True, False)
    >>> delegable(["run", "s.toml", "--cluster=local"]), delegable(["status"]), delegable(["run", "--help"])
    (False, False, False)
    """
    words = [a for a in argv if not a.startswith("-")]
    if not words or words[0] != "run":
        return False
    for a in argv:
        if a in ("-h", "--help") or a.split("=", 1)[0] in _CLUSTER_FLAGS:
            return False
    return True


def delegate(argv: list[str]) -> int | None:
    """Run ``lvuq ARGV`` in a driver forked by the kept cluster's fork server; its exit code, or None when
    this command must run itself (no server, delegation off, not an ``lvuq run`` without cluster options)."""
    if os.environ.get("LVUQ_NO_FORK_SERVER", "").lower() in ("1", "yes", "true") or not delegable(argv):
        return None
    from lvuq.workflow.phases import process_start

    kept = running()
    if kept is None or not (Path(kept.folder) / SOCKET).exists():
        return None
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(str(Path(kept.folder) / SOCKET))
        msg = json.dumps({"argv": list(argv), "cwd": os.getcwd(), "env": dict(os.environ),
                          "started": process_start(), "pid": os.getpid()}).encode() + b"\n"
        sent = socket.send_fds(conn, [msg], [0, 1, 2])  # the descriptors go with the first bytes
        conn.sendall(msg[sent:])
        reply = _read_line(conn)
        child = int(json.loads(reply)["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        conn.close()
        return None  # nothing ran: this command runs itself

    def forward(sig, _frame):
        try:
            os.kill(child, sig)
        except ProcessLookupError:
            pass

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, forward)
    try:
        line = _read_line(conn)
        return int(json.loads(line)["exit"]) if line else _lost(child)
    except (OSError, ValueError, KeyError, TypeError):
        return _lost(child)
    finally:
        conn.close()


def _lost(child: int) -> int:
    print(f"lvuq: error: the driver (pid {child}, forked by the kept cluster) ended without an exit code",
          file=sys.stderr)
    return 1


def _read_line(conn: socket.socket, data: bytes = b"", limit: int = _MAX_MESSAGE) -> bytes:
    """One newline-terminated message (without the newline), going on from ``data`` already received;
    b"" when the peer closed first or the message outgrew ``limit`` bytes."""
    while not data.endswith(b"\n"):
        try:
            chunk = conn.recv(65536)
        except InterruptedError:  # a forwarded signal: go on waiting
            continue
        if not chunk or len(data) + len(chunk) > limit:
            return b""
        data += chunk
    return data[:-1]


# ---- the server, in the kept cluster's folder ---------------------------------------------------------------


def _prepare_imports() -> None:
    """What a driver of ``lvuq run`` imports, imported once here (the children inherit it)."""
    import numpy  # noqa: F401
    import scipy.special  # noqa: F401 - the design's inverse CDFs
    import zarr  # noqa: F401
    from distributed import Client  # noqa: F401

    import lvuq.cli.studies  # noqa: F401
    import lvuq.models.lv  # noqa: F401
    import lvuq.sweep.compact  # noqa: F401
    import lvuq.sweep.runner  # noqa: F401
    import lvuq.workflow.analysis  # noqa: F401
    import lvuq.workflow.report  # noqa: F401
    import lvuq.workflow.run  # noqa: F401
    import lvuq.workflow.scan  # noqa: F401


def serve(folder: str | Path, parent: int | None = None) -> int:
    """Fork a driver per connection on ``folder/driver.sock`` until SIGTERM or until ``parent`` (the kept
    cluster's process) is gone."""
    import threading

    folder = Path(folder)
    _prepare_imports()
    if threading.active_count() != 1:  # a fork of a process with threads is not safe
        print(f"fork server not started: {threading.active_count()} threads after the imports", flush=True)
        return 1
    path = folder / SOCKET
    path.unlink(missing_ok=True)
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)
    try:
        server.bind(str(path))
    finally:
        os.umask(old)
    server.listen(16)
    server.settimeout(1.0)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(f"fork server listening on {path}", flush=True)
    try:
        while not stopping and (parent is None or os.getppid() == parent):
            _reap()
            try:
                conn, _ = server.accept()
            except (TimeoutError, socket.timeout, InterruptedError):
                continue
            fds: list[int] = []
            try:
                conn.settimeout(10.0)  # a command that connects and sends nothing does not hold the server
                first, fds, _, _ = socket.recv_fds(conn, _MAX_MESSAGE, 3)
                request = json.loads(_read_line(conn, first))
                if len(fds) != 3:
                    raise ValueError("three descriptors expected")
                conn.settimeout(None)
            except (OSError, ValueError):
                for fd in fds:
                    os.close(fd)
                conn.close()
                continue
            pid = os.fork()
            if pid == 0:
                server.close()
                _child(conn, request, fds)  # never returns
            conn.close()
            for fd in fds:
                os.close(fd)
    finally:
        server.close()
        path.unlink(missing_ok=True)
    return 0


def _reap() -> None:
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def _child(conn: socket.socket, request: dict, fds: list[int]) -> None:
    """The forked driver: the command's descriptors, folder and environment, then :func:`lvuq.cli.main`."""
    import threading

    code = 1
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for target, fd in zip((0, 1, 2), fds):
            os.dup2(fd, target)
            os.close(fd)
        sys.stdout.reconfigure(line_buffering=os.isatty(1))  # as Python sets it for the command's own stdout
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        os.environ["LVUQ_COMMAND_START"] = repr(float(request["started"]))
        quiet_distributed_for(request["argv"])  # as lvuq run's own
        _refresh_dask_config()
        sys.argv = ["lvuq", *request["argv"]]
        conn.sendall(json.dumps({"pid": os.getpid()}).encode() + b"\n")

        def watch():  # the command gone (killed): this driver goes too, as the command would have
            while True:
                try:
                    if not conn.recv(1):
                        break
                except OSError:
                    break
            os.kill(os.getpid(), signal.SIGKILL)

        threading.Thread(target=watch, name="lvuq-command-watch", daemon=True).start()
        from lvuq.cli import main

        code = main(request["argv"])
    except BaseException as exc:  # noqa: BLE001 - a child never returns into the server's loop
        try:
            print(f"lvuq: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        except Exception:  # noqa: BLE001
            pass
        code = 130 if isinstance(exc, KeyboardInterrupt) else 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001
                pass
        try:
            conn.sendall(json.dumps({"exit": int(code)}).encode() + b"\n")
        except OSError:
            pass
        os._exit(int(code))


def _refresh_dask_config() -> None:
    """Dask's configuration and distributed's logging from the command's environment (they were read from
    the server's at its imports)."""
    import dask
    from distributed.config import initialize_logging

    dask.config.refresh()
    initialize_logging(dask.config.config)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="python -m lvuq.cli.forkserver")
    ap.add_argument("--dir", required=True)
    ap.add_argument("--parent", type=int, default=None)
    a = ap.parse_args()
    sys.exit(serve(a.dir, a.parent))

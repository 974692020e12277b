"""One driver per study: the study's lease, held while a driver runs, extends, compacts or merges it.

Every driver that writes a study (``lvuq run`` and the studies of a
collection or a scan, adaptive batches, ``lvuq compact``, the merges of
per-role compaction, ``lvuq analyze`` storing surrogates) holds the study's
lease (:func:`study_lease`) before it submits or writes anything, and gives
it back at the end, also when it fails. A second driver of the same study
refuses at once (:class:`~lvuq.errors.StudyBusyError`, one line naming the
holder: exit 2); readers (``status``, ``query``, ``analyze``, ``report``,
xarray) take no lease.

The lease lives in the study folder, as Zarr groups (so that the store stays
a plain Zarr hierarchy): ``<store>/<study>/_lease/<n>/zarr.json`` is
generation ``n`` of the lease, its attribute ``lease`` the holder's record
(``host``, ``pid``, ``started``, ``heartbeat``, ``released``, ``command``, ...).
The current lease is the highest generation. A driver takes generation
``n + 1`` by renaming a folder it wrote whole (``_lease/tmp-<token>``) to
``_lease/<n + 1>``: a rename onto an existing, non-empty folder fails, so of
two drivers that try at the same moment exactly one wins, on any POSIX file
system (NFS included); the loser reads the winner's record and refuses. The
holder rewrites its record every :data:`HEARTBEAT` seconds (temporary file,
``os.replace``) from a daemon thread, and marks it released at the end;
generations are never reused.

A lease is free when its record is released, or stale when its holder is
gone: on the same machine (host name, boot and pid namespace) its pid is
dead or now another process, or its heartbeat is older than
:data:`TIMEOUT` seconds. A free or stale lease is taken (stale: with a
warning); a live one only with ``take_over`` (``--take-over``, which asks
first). A holder whose lease was taken over, or whose study folder vanished,
notices at its next write of the study (:func:`study_lease` nested in the
writers, :meth:`Lease.check`) and stops with one line.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import re
import shutil
import socket
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Iterator

from lvuq.errors import StoreError, StudyBusyError
from lvuq.stophook import stop_point

__all__ = ["HEARTBEAT", "LEASE", "TIMEOUT", "Lease", "describe", "lease_state", "study_lease"]

log = logging.getLogger(__name__)

#: The subgroup of a study folder that holds the lease's generations.
LEASE = "_lease"
#: Seconds between two heartbeats of the holder.
HEARTBEAT = 5.0
#: A lease whose heartbeat is older than this (s) is stale: its holder is taken to be gone.
#: Twelve heartbeats: a loaded machine or a slow shared file system never loses a live lease.
TIMEOUT = 60.0
_GROUP = {"zarr_format": 3, "node_type": "group", "attributes": {}}
_GEN = re.compile(r"^\d+$")


def _read_text(path: str) -> str:
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return ""


def _pid_start(pid: int) -> str:
    """The start time of process ``pid`` (clock ticks since boot; "" if unknown): tells a reused pid."""
    stat = _read_text(f"/proc/{pid}/stat")
    return stat.rsplit(")", 1)[-1].split()[19] if stat else ""


def _machine() -> dict:
    """What makes a pid comparable: host name, boot and pid namespace."""
    try:
        pidns = os.readlink("/proc/self/ns/pid")
    except OSError:
        pidns = ""
    return {"host": socket.gethostname(), "boot": _read_text("/proc/sys/kernel/random/boot_id"), "pidns": pidns}


def _record(token: str) -> dict:
    import lvuq

    now = time.time()
    return {"token": token, **_machine(), "pid": os.getpid(), "pid_start": _pid_start(os.getpid()),
            "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:])[:300] if sys.argv else "",
            "lvuq_version": lvuq.__version__, "started": now, "heartbeat": now, "released": None}


def _write_record(folder: Path, rec: dict) -> None:
    """The record as the ``lease`` attribute of the group ``folder`` (atomic: temporary file, os.replace)."""
    _atomic_text(folder / "zarr.json", json.dumps(dict(_GROUP, attributes={"lease": rec}), indent=1))


def _atomic_text(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (temporary file, os.replace; removed if the write fails)."""
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.partial"
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _read_record(folder: Path) -> dict | None:
    try:
        return json.loads((folder / "zarr.json").read_text())["attributes"]["lease"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _generations(lease_dir: Path) -> list[int]:
    try:
        return sorted(int(e.name) for e in os.scandir(lease_dir) if _GEN.match(e.name))
    except FileNotFoundError:
        return []


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def describe(rec: dict, now: float | None = None) -> str:
    """``pid P on host H since T (heartbeat 3 s ago)`` of a holder record."""
    age = max(0.0, (now or time.time()) - float(rec.get("heartbeat") or 0))
    return (f"pid {rec.get('pid')} on host {rec.get('host')} since {_when(float(rec.get('started') or 0))} "
            f"(heartbeat {age:.0f} s ago)")


def _state(rec: dict | None, now: float) -> tuple[str, str]:
    """``("held" | "stale" | "released", why)`` of a generation's record."""
    if rec is None:
        return "stale", "unreadable lease record"
    if rec.get("released"):
        return "released", f"released at {_when(float(rec['released']))}"
    here = _machine()
    if all(rec.get(k) == here[k] for k in ("host", "boot", "pidns")):
        pid = int(rec.get("pid", -1))
        if pid == os.getpid():  # not held by this process (study_lease knows its own): left by an earlier call
            return "stale", "left by this process"
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return "stale", f"pid {pid} is gone"
        except PermissionError:
            pass  # alive, another user's
        if rec.get("pid_start") and _pid_start(pid) not in ("", rec["pid_start"]):
            return "stale", f"pid {pid} is gone (the number is now another process's)"
    age = now - float(rec.get("heartbeat") or 0)
    if age > TIMEOUT:
        return "stale", f"heartbeat {age:.0f} s ago, more than the {TIMEOUT:.0f} s timeout"
    return "held", "alive"


def lease_state(store_path: str | Path, study: str) -> dict | None:
    """The study's current lease for ``lvuq status``: the holder record with ``state`` ("held",
    "stale" or "released"), ``why``, ``generation`` and ``heartbeat_age`` (s); None if never leased."""
    lease_dir = Path(store_path) / study / LEASE
    gens = _generations(lease_dir)
    if not gens:
        return None
    now = time.time()
    rec = _read_record(lease_dir / str(gens[-1]))
    state, why = _state(rec, now)
    out = dict(rec or {}, state=state, why=why, generation=gens[-1])
    out.pop("token", None)
    if rec:
        out["heartbeat_age"] = max(0.0, now - float(rec.get("heartbeat") or 0))
    return out


class Lease:
    """Generation ``gen`` of a study's lease, held by this process (see the module docstring)."""

    def __init__(self, lease_dir: Path, study: str, gen: int, rec: dict):
        self.lease_dir, self.study, self.gen, self.rec = lease_dir, study, gen, rec
        self.folder = lease_dir / str(gen)
        self.lost: str | None = None
        self._stop = threading.Event()
        self._warned = False
        self._thread = threading.Thread(target=self._beat, name=f"lvuq-lease-{study}", daemon=True)
        self._thread.start()

    def _verify(self) -> None:
        """Set :attr:`lost` if another driver took a later generation or the lease vanished."""
        if self.lost:
            return
        later = [g for g in _generations(self.lease_dir) if g > self.gen]
        if later:
            rec = _read_record(self.lease_dir / str(later[-1]))
            self.lost = f"taken over by {describe(rec) if rec else 'another driver'}"
        elif (_read_record(self.folder) or {}).get("token") != self.rec["token"]:
            self.lost = f"its lease {self.folder} vanished (store folder deleted or moved?)"

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT):
            self._verify()
            if self.lost:
                log.error("study %r: %s; this driver stops at its next write of the study", self.study, self.lost)
                return
            try:
                self.rec["heartbeat"] = time.time()
                _write_record(self.folder, self.rec)
            except OSError as exc:  # e.g. a full file system: the lease stays, its heartbeat ages
                if not self._warned:
                    log.warning("study %r: cannot refresh the lease heartbeat: %s", self.study, exc)
                    self._warned = True

    def check(self) -> None:
        """Raise StoreError (one line) if this process no longer holds the lease."""
        self._verify()
        if self.lost:
            raise StoreError(f"study {self.study!r}: {self.lost}; stopped before writing more")

    def release(self) -> None:
        """Stop the heartbeat and mark the record released (unless the lease was lost)."""
        self._stop.set()
        self._thread.join(timeout=2 * HEARTBEAT)
        self._verify()
        if self.lost:
            return
        self.rec["released"] = time.time()
        with contextlib.suppress(OSError):
            _write_record(self.folder, self.rec)


_HELD: dict[str, list] = {}  # study folder -> [Lease, depth]: nested study_lease() calls of this process
_LOCK = threading.Lock()


def _ensure_groups(store: Path, study: str) -> Path:
    """``<store>/<study>/_lease`` as Zarr groups (a new store root and an empty study group if needed)."""
    from lvuq.sweep.store import open_store

    if not (store / "zarr.json").is_file():
        if store.exists():
            raise StoreError(f"{store}: exists and is not a Zarr store; choose another --store")
        open_store(store, "a")
    folder = store / study
    for group in (folder, folder / LEASE):
        if not (group / "zarr.json").is_file():
            group.mkdir(exist_ok=True)
            _atomic_text(group / "zarr.json", json.dumps(_GROUP, indent=2))
    return folder / LEASE


def _acquire(store: Path, study: str, take_over: bool | Callable[[str], bool]) -> Lease:
    try:
        lease_dir = _ensure_groups(store, study)
    except OSError as exc:
        raise StoreError(f"{store}/{study}: cannot take the study's lease: {exc.strerror or exc}") from exc
    forced, floor = None, -1
    for _ in range(100):
        gens = _generations(lease_dir)
        top = max(gens[-1] if gens else -1, floor)  # floor: a generation seen taken (a listing may lag, NFS)
        taken = None  # the warning to give once the lease is ours
        if top >= 0:
            rec = _read_record(lease_dir / str(top))
            state, why = _state(rec, time.time())
            if state == "held":
                line = f"study {study!r} is being run by {describe(rec)}"
                if forced is None:
                    forced = take_over(line) if callable(take_over) else bool(take_over)
                if not forced:
                    raise StudyBusyError(f"{line}; wait for it to end, or pass --take-over if it is gone")
                taken = f"{line}: taking its lease over (--take-over)"
            elif state == "stale":
                who = f"pid {rec.get('pid')} on host {rec.get('host')}" if rec else "an unknown driver"
                taken = f"study {study!r}: taking over the lease of {who}: {why}"
        token = uuid.uuid4().hex
        rec = _record(token)
        tmp = lease_dir / f"tmp-{token}"  # lvuq.sweep.chunkfiles.TEMPORARY_FOLDER: readers pass over it
        try:
            tmp.mkdir()
            _write_record(tmp, rec)
            stop_point("lease.commit")
            os.rename(tmp, lease_dir / str(top + 1))  # fails if another driver took generation top + 1
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):  # another driver took generation top + 1
                floor = top + 1
                continue
            if exc.errno == errno.ENOENT:  # our attempt was cleaned up by the winner
                continue
            raise StoreError(f"{store}/{study}: cannot take the study's lease: {exc.strerror or exc}") from exc
        if taken:
            log.warning("%s", taken)
        lease = Lease(lease_dir, study, top + 1, rec)
        for entry in os.scandir(lease_dir):  # earlier generations and abandoned attempts
            if entry.is_dir() and entry.name != str(top + 1) and (
                    (_GEN.match(entry.name) and int(entry.name) < lease.gen) or entry.name.startswith("tmp-")):
                shutil.rmtree(entry.path, ignore_errors=True)
        stop_point("lease.acquired")
        return lease
    raise StudyBusyError(f"study {study!r}: could not take its lease (other drivers keep taking it)")


@contextlib.contextmanager
def study_lease(store_path: str | Path, study: str,
                take_over: bool | Callable[[str], bool] = False) -> Iterator[Lease]:
    """Hold the lease of ``study`` in the store for the ``with`` block (see the module docstring).

    Parameters
    ----------
    store_path, study
        The store (created if missing, as an empty Zarr store) and the study (its folder and
        ``_lease`` group are created if missing: an empty study group is an unfinished creation,
        which :func:`lvuq.sweep.prepare.prepare_study` completes).
    take_over
        Take a live holder's lease too: True, or a function called with the one-line
        description of the holder that returns whether to take it over (the CLI asks).

    Raises
    ------
    StudyBusyError
        Another driver holds the lease (one line: pid, host, start, heartbeat age).
    StoreError
        The lease cannot be written (read-only or full file system, not a store), or a
        lease this process holds was taken over or vanished.

    Nested calls for the same study in one process (the writers call it
    themselves) share the outer lease after checking that it is still held.
    """
    key = os.path.realpath(os.path.join(os.fspath(store_path), study))
    with _LOCK:
        held = _HELD.get(key)
        if held:
            held[1] += 1
    if held:
        try:
            held[0].check()
            yield held[0]
        finally:
            with _LOCK:
                held[1] -= 1
        return
    lease = _acquire(Path(store_path), study, take_over)
    with _LOCK:
        _HELD[key] = [lease, 1]
    try:
        yield lease
    finally:
        with _LOCK:
            del _HELD[key]
        lease.release()

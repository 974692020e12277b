"""Where the time of one ``lvuq run`` goes: named phases on the clock of the process.

A :class:`Phases` records intervals (start-up, checks, cluster, prepare,
warm-up - of the workers, on their clocks -, sampling, analysis, report, shutdown) as seconds since its origin, by
default the start of the process (so the start-up phase holds the
interpreter and the imports before the command ran). Each finished phase is
logged at INFO (``lvuq -v run`` prints one line per phase) and the whole
timeline goes into the study's run record (:func:`lvuq.sweep.provenance.record_phases`).
Phases may overlap: the study checks run while the cluster starts.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time

__all__ = ["Phases", "process_start"]

log = logging.getLogger(__name__)


def process_start() -> float:
    """Unix time at which this process started (Linux ``/proc``, to a clock tick; else psutil; else now);
    for a driver forked by the kept cluster's fork server, when its command started (``LVUQ_COMMAND_START``)."""
    forked = os.environ.get("LVUQ_COMMAND_START")
    if forked:
        try:
            return float(forked)
        except ValueError:
            pass
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])  # field 22, starttime, in clock ticks since boot
        # the age of the process on the boot clock: /proc/stat's btime is whole seconds, which
        # would misplace the origin by up to one second
        age = time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
        return time.time() - age
    except (OSError, ValueError, IndexError, AttributeError):
        pass
    try:
        import psutil

        return float(psutil.Process().create_time())
    except Exception:  # noqa: BLE001 - a timeline without the interpreter's start is still one
        return time.time()


class Phases:
    """A timeline of named phases, in seconds since ``origin`` (unix time; default the process start).

    Examples
    --------
    >>> p = Phases(origin=100.0)
    >>> p.add("checks", 100.5, 100.75)
    >>> p.as_dict()["checks"]
    {'start': 0.5, 'end': 0.75, 'seconds': 0.25}
    """

    def __init__(self, origin: float | None = None):
        self.origin = process_start() if origin is None else float(origin)
        self._items: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()  # phases of the cluster's workers are added from Dask's callback thread

    def add(self, name: str, start: float, end: float | None = None) -> None:
        """Record phase ``name`` from ``start`` to ``end`` (unix times; end: now); logged at INFO. A phase
        added again (the batches of an adaptive design, the warm-up of each worker) spans them all."""
        end = time.time() if end is None else end
        a, b = start - self.origin, end - self.origin
        with self._lock:
            if name in self._items:
                a, b = min(a, self._items[name][0]), max(b, self._items[name][1])
            self._items[name] = (a, b)
        log.info("phase %-9s %7.2f -> %7.2f s (%.2f s)", name, a, b, b - a)

    @contextlib.contextmanager
    def phase(self, name: str):
        """Time the body of a ``with`` block as phase ``name``."""
        t0 = time.time()
        try:
            yield
        finally:
            self.add(name, t0)

    def seconds(self, name: str) -> float | None:
        """Length of phase ``name`` (s), None when not recorded."""
        with self._lock:
            item = self._items.get(name)
        return None if item is None else item[1] - item[0]

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{name: {"start", "end", "seconds"}}`` in seconds since the origin, rounded to 1 ms."""
        with self._lock:
            items = dict(self._items)
        return {k: {"start": round(a, 3), "end": round(b, 3), "seconds": round(b - a, 3)} for k, (a, b) in items.items()}

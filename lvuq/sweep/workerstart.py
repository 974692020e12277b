"""What a worker process of a local cluster lvuq starts does first (Dask preload ``lvuq.sweep.workerstart``).

:func:`dask_setup` runs in each worker process when its Dask worker starts
(:func:`lvuq.sweep.clusters.connect` passes this module as ``preload``). It
makes the process end at once when its Dask worker has closed: Python's
teardown of a process that loaded numba, MKL, scipy and distributed takes
0.25-0.6 s of CPU (measured, ``benchmarks/bench_latency.py``) and, on a
loaded machine, longer than the nanny's 4 s before it kills the process -
every local study waited for that at its end. By then the worker has
written everything (each sample's chunks are written in its task), so
nothing is lost; only module teardown is skipped. Workers of clusters lvuq
does not start are left as they are.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys

__all__ = ["dask_setup", "exit_at_once"]


def exit_at_once(code: int = 0) -> None:
    """Flush the standard streams and the logging handlers, end this process's fork server of workers (and
    wait for it, :func:`lvuq.sweep.workerfork.stop`), then end the process (``os._exit(code)``)."""
    from lvuq.sweep import workerfork

    workerfork.stop()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed stream: nothing left to flush
            pass
    logging.shutdown()
    os._exit(code)


def dask_setup(worker) -> None:
    """Dask preload hook: at interpreter exit, the exit handlers registered before this one are skipped too
    (distributed's, all of them done by then); those registered later (imports of the tasks) still run.
    A worker forked by :mod:`lvuq.sweep.workerfork` moves to the folder of the process that started it."""
    from lvuq.sweep.workerfork import CWD_VARIABLE

    folder = os.environ.pop(CWD_VARIABLE, None)
    if folder:
        try:
            os.chdir(folder)
        except OSError as exc:
            logging.getLogger(__name__).warning("worker stays in %s: %s", os.getcwd(), exc)
    atexit.register(exit_at_once)

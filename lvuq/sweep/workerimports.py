"""What the worker processes of a local cluster import before they are forked (:mod:`lvuq.sweep.workerfork`).

Imported once, in the fork server of the local cluster, whose children - the
worker processes - then start with these modules loaded: Dask's worker, numpy,
scipy.sparse, numba (with what it loads for the first cached kernel), zarr
and the LV model's solver. The BLAS thread settings of workers are set first,
since MKL and OpenBLAS read them when they load (in the fork server only:
imported elsewhere, the module changes neither the environment nor how the
process exits). Nothing here may fail the
fork server: a module that does not import (a broken install) is skipped,
and the worker imports it itself when a task needs it, or reports the error
then. The analysis and the report's figures are preloaded by
:mod:`lvuq.workflow.workerimports` where the workflow asks for it.
"""

from __future__ import annotations

import atexit
import importlib
import os

from lvuq.models.workerenv import BLAS_ENV
from lvuq.sweep.workerfork import SAFE_PATH_MARK
from lvuq.sweep.workerstart import exit_at_once

#: Whether this process is a fork server that :func:`lvuq.sweep.workerfork.start` started (it sets the mark in
#: the environment only for that start); imported anywhere else, this module only imports.
IN_FORK_SERVER = SAFE_PATH_MARK in os.environ
if IN_FORK_SERVER:
    # The fork server ends (its parent gone) without the teardown of what it imported. Its children, the
    # workers, never run it: multiprocessing ends them with os._exit. Another process keeps its own exit
    # (and exit status: a test run that imported this module must still fail when a test fails).
    atexit.register(exit_at_once)
    os.environ.update(BLAS_ENV)
    if os.environ.pop(SAFE_PATH_MARK) == "unset":
        os.environ.pop("PYTHONSAFEPATH", None)

#: Modules a worker of an LV study needs, in import order
MODULES = (
    "distributed",
    "distributed.nanny",
    "numpy",
    "scipy.sparse",
    "scipy.sparse.linalg",
    "numba",
    # what numba imports when it loads the first cached kernel
    "numba.np.arrayobj",
    "numba.cpython.unicode",
    "numba.cpython.charseq",
    "numba.cpython.hashing",
    "numba.cpython.slicing",
    "numba.cpython.randomimpl",
    "zarr",
    "lvuq.sweep.workerstart",
    "lvuq.sweep.store",
    "lvuq.sweep.models",
    "lvuq.sweep.warmup",
    "lvuq.models.lv",
    "lvuq.models.warmstarts",
    "lvuq.lv.model",
    "lvuq.lv.outputs",
    "lvuq.lv.strains",
    "lvuq.lv.sections",
    "lvuq.lv.moving",
    "lvuq.mechanics.solution",
    "lvuq.mechanics.problem",
    "lvuq.mechanics.kernels",
    "lvuq.mechanics.kernels_guccione",
    "lvuq.mechanics.kernels_assembly",
    "lvuq.mechanics.krylov",
    "lvuq.mechanics.pardiso",
    "lvuq.fibers.ldrb",
    "lvuq.fibers.perturbation",
)


def preload(modules) -> list[str]:
    """Import ``modules``, skipping those that fail; the names imported."""
    loaded = []
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - the worker imports it itself if a task needs it
            continue
        loaded.append(name)
    return loaded


#: what the fork server imported
loaded = preload(MODULES)

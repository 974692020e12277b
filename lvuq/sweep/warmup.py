"""Warming a worker up before its first sample: the model built, compiled and primed.

:func:`warm_up` runs as one Dask task per worker as soon as the cluster is
there, while the driver still computes the KL basis and prepares the store:
it prepares the worker's model (:func:`lvuq.models.prepared`; for the LV: the
forward map with its mesh, FE space, LDRB Laplace solves, compiled kernels and
linear-solver set-up) and primes it (:meth:`lvuq.models.ModelKind.warm_up`; the
LV solves the nominal problem, whose displacement becomes the warm start of
the worker's first sample). Its result is data, never a failure of the study.
"""

from __future__ import annotations

import logging
import time
from typing import Mapping

from lvuq.models import prepared

__all__ = ["warm_up"]

log = logging.getLogger(__name__)


def warm_up(task: Mapping) -> dict:
    """Build (and prime) this worker's model for ``task``; returns what was done, how long it took
    (``seconds``) and when (``started_at``, ``ended_at``: unix times of the worker's clock)."""
    t0, started = time.perf_counter(), time.time()
    try:
        kind, state = prepared(task)
        done = {"model": task["model"], **kind.warm_up(state, task)}
    except Exception as exc:  # noqa: BLE001 - the samples will report what is wrong
        log.warning("warm-up failed: %s: %s", type(exc).__name__, exc)
        done = {"model": task["model"], "built": False, "error": f"{type(exc).__name__}: {exc}"}
    return {**done, "seconds": time.perf_counter() - t0, "started_at": started, "ended_at": time.time()}

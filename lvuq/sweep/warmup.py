"""Warming a worker up before its first sample: the model built, compiled and primed.

:func:`warm_up` runs as one Dask task per worker as soon as the cluster is
there, while the driver still computes the KL basis and prepares the store:
it builds the worker's LV forward map (mesh, FE space, LDRB Laplace solves,
compiled kernels, linear-solver set-up) and solves the nominal problem (the
fixed values and Model A means), whose displacement becomes the warm start of
the worker's first sample. Its result is data, never a failure of the study.
"""

from __future__ import annotations

import logging
import time
from typing import Mapping

from lvuq.sweep import models

__all__ = ["warm_up"]

log = logging.getLogger(__name__)


def warm_up(task: Mapping) -> dict:
    """Build (and prime) this worker's model for ``task``; returns what was done and how long it took."""
    t0 = time.perf_counter()
    if task["model"] != "lv":
        return {"model": task["model"], "built": False, "seconds": 0.0}
    from lvuq.lv.model import model_a_means

    try:
        params = dict(model_a_means(), **{k: float(v) for k, v in task["fixed"].items()})
        done = models.prime_lv(task["options"], {n: params[n] for n in task["model_inputs"]})
        return {"model": "lv", **done, "seconds": time.perf_counter() - t0}
    except Exception as exc:  # noqa: BLE001 - the samples will report what is wrong
        log.warning("warm-up failed: %s: %s", type(exc).__name__, exc)
        return {"model": "lv", "built": False, "error": f"{type(exc).__name__}: {exc}",
                "seconds": time.perf_counter() - t0}

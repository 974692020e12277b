"""Test helpers of the lvuq.uq tests: a small study store written with zarr
directly, following docs/store.md (format 1), independent of lvuq.sweep.store."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from lvuq.sweep.design import unit_points
from lvuq.sweep.distributions import to_inputs
from lvuq.uq.pce import n_terms

ROLE_CODES = {"collocation": 0, "validation": 1, "qmc": 2}


def design_samples(inputs: Sequence[dict], orders: Sequence[int], oversampling: Sequence[float],
                   validation: int, qmc: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x (n, d), role (n,), role_index (n,) of a design like lvuq.sweep.design's."""
    d = len(inputs)
    n_coll = max(math.ceil(r * n_terms(o, d)) for o in orders for r in oversampling)
    xs, roles, idx = [], [], []
    for code, n in enumerate((n_coll, validation, qmc)):
        if n:
            xs.append(to_inputs(unit_points("halton", d, code, 0, n), inputs))
            roles.append(np.full(n, code, np.int8))
            idx.append(np.arange(n, dtype=np.int64))
    return np.concatenate(xs), np.concatenate(roles), np.concatenate(idx)


def make_store(path: Path, study: str, inputs: Sequence[dict], model: Callable[[np.ndarray], np.ndarray],
               qois: Sequence[str] = ("y",), orders: Sequence[int] = (1, 2, 3),
               oversampling: Sequence[float] = (1, 2), validation: int = 50, qmc: int = 200,
               failed: Sequence[int] = (), pending: Sequence[int] = (), model_name: str = "ishigami") -> Path:
    """Write a complete study group to a Zarr v3 store at ``path``.

    ``model(x (n, d)) -> (n,) or (n, q)``; sample numbers in ``failed`` are
    recorded as failed (y NaN, a reason), those in ``pending`` as not done.
    """
    import zarr
    from zarr.storage import LocalStore

    x, role, role_index = design_samples(inputs, orders, oversampling, validation, qmc)
    n, d, q = x.shape[0], x.shape[1], len(qois)
    y = np.asarray(model(x), dtype=float).reshape(n, q)
    status = np.full(n, 2, np.int8)
    error = np.full(n, "", dtype=object)
    for i in failed:
        y[i] = np.nan
        status[i] = 3
        error[i] = "ConvergenceError: Newton did not converge at load step 3"
    for i in pending:
        y[i] = np.nan
        status[i] = 0
    root = zarr.open_group(store=LocalStore(path), mode="a", zarr_format=3)
    g = root.create_group(study)
    spec = {"study": {"name": study, "model": model_name}, "inputs": list(inputs),
            "design": {"orders": list(orders), "oversampling": list(oversampling), "rule": "halton",
                       "validation": validation, "qmc": qmc}}
    n_coll = int(np.sum(role == 0))

    def arr(name, data, dims, dtype, fill, attrs=None):
        data = np.asarray(data)
        chunks = (1,) + data.shape[1:] if dims[0] == "sample" else data.shape
        a = g.create_array(name, shape=data.shape, chunks=chunks, dtype=dtype, fill_value=fill,
                           dimension_names=dims, attributes=attrs or {})
        a[...] = data

    arr("sample", np.arange(n), ["sample"], "int64", -1)
    arr("input", np.array([s["name"] for s in inputs]), ["input"], str, "")
    arr("qoi", np.array(list(qois)), ["qoi"], str, "")
    arr("x", x, ["sample", "input"], "float64", np.nan)
    arr("role", role, ["sample"], "int8", 0,
        {"flag_values": [0, 1, 2], "flag_meanings": "collocation validation qmc"})
    arr("role_index", role_index, ["sample"], "int64", -1)
    arr("y", y, ["sample", "qoi"], "float64", np.nan)
    arr("error", error.astype(str), ["sample"], str, "")
    arr("wall_time", np.full(n, 0.01), ["sample"], "float64", np.nan)
    arr("newton_iterations", np.zeros(n, np.int32), ["sample"], "int32", -1)
    arr("attempts", np.ones(n, np.int8), ["sample"], "int8", 0)
    arr("status", status, ["sample"], "int8", 0,
        {"flag_values": [0, 1, 2, 3], "flag_meanings": "pending running ok failed"})
    g.attrs.update({
        "lvuq_format": 1, "lvuq_version": "0.1.0", "study": study, "model": model_name,
        "spec": spec, "spec_hash": hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest(),
        "inputs": list(inputs), "fixed": {}, "qois": list(qois),
        "design": dict(spec["design"], n_collocation=n_coll,
                       counts={"collocation": n_coll, "validation": validation, "qmc": qmc}),
        "n_samples": n,
    })
    return path

"""Evaluating the samples of a study on a worker.

The model itself is a kind of the registry (:mod:`lvuq.models`): the LV FE
model, the analytic test functions, a user's Python function or program.
Each worker prepares a kind's state once (:func:`lvuq.models.prepared`: the LV
forward map and its warm starts, an imported function) and keeps it.

:func:`run_batch` is the Dask task of a batch of samples (one for the LV
model, thousands for cheap models; sized by :mod:`lvuq.sweep.runner`): it
skips samples already recorded as ok (so a sample is never computed twice),
marks the others running, evaluates them, retries a failed evaluation once
with ``careful=True`` where the kind asks for it (the LV solver's careful load
stepping), and writes the results to the store with one write per array and
run of blocks (data first, status last), with the sample's provenance (run,
worker, end time).

The task description ``task`` is a small dict built by the driver
(:func:`task_spec`): model kind, options, the model's input names, the
uncertain input names (column order of ``x``), fixed values, QoI column
names, store path, study name, number of samples, whether a KL random field
is present and the folders to import user code from.
"""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from lvuq.models import Evaluation, Row, clear_prepared, get_kind, prepared
from lvuq.stophook import stop_point
from lvuq.sweep import store as _store
from lvuq.sweep.attachments import read_kl
from lvuq.sweep.provenance import worker_identity

__all__ = ["Evaluation", "clear_caches", "evaluate", "evaluate_rows", "preflight", "run_batch", "run_sample",
           "task_spec"]

log = logging.getLogger(__name__)


def task_spec(study, store_path: str | Path, n_samples: int) -> dict:
    """The small, picklable description of a study that each task carries."""
    kind = get_kind(study.model)
    model_inputs = kind.model_inputs(study.options, study.fixed, study.input_names)
    return {"model": study.model, "options": dict(study.options), "model_inputs": list(model_inputs),
            "inputs": study.input_names, "fixed": dict(study.fixed), "qois": study.qois,
            "random_field": study.random_field is not None, "store": str(store_path),
            "study": study.name, "n_samples": int(n_samples), "spec_hash": study.spec_hash()}


def clear_caches() -> None:
    """Forget the prepared models (forward maps, warm starts, imported functions) of this process."""
    clear_prepared()


def preflight(task: Mapping) -> None:
    """Prove in the driver that the study's model can run (:meth:`lvuq.models.ModelKind.preflight`)."""
    get_kind(task["model"]).preflight(task)


def fiber_modes(task: Mapping) -> np.ndarray | None:
    """The KL random fiber-angle field's change per unit of each coefficient (n_vertices, n_kl) rad: the modes
    times the square roots of their eigenvalues (one array per stored basis, kept); None without a field."""
    if not task["random_field"]:
        return None
    return _scaled_modes(str(task["store"]), task["study"], task.get("spec_hash", ""))


@functools.lru_cache(maxsize=8)
def _scaled_modes(store: str, study: str, spec_hash: str) -> np.ndarray:
    eig, modes, _ = read_kl(store, study, spec_hash)
    out = modes * np.sqrt(np.maximum(eig[:modes.shape[1]], 0.0))
    out.flags.writeable = False
    return out


def fiber_angle(task: Mapping, values: Mapping[str, float]) -> np.ndarray | None:
    """The KL random fiber-angle field (n_vertices,) rad at the sample's eta (``fiber_modes @ eta``), or None."""
    scaled = fiber_modes(task)
    if scaled is None:
        return None
    return scaled @ np.array([values[f"eta_{k}"] for k in range(1, scaled.shape[1] + 1)])


def _row(task: Mapping, i: int, x: Sequence[float], attempt: int = 1, careful: bool = False) -> Row:
    values = dict(task["fixed"])
    z = tuple(float(v) for v in x)
    values.update(zip(task["inputs"], z))
    return Row(int(i), values, z, attempt, careful, fiber_angle(task, values), fiber_modes(task))


def _failed(task: Mapping, exc: BaseException, t0: float) -> Evaluation:
    reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
    return Evaluation.failed(len(task["qois"]), reason, time.perf_counter() - t0)


def evaluate_rows(task: Mapping, rows: Sequence[Row]) -> list[Evaluation]:
    """Evaluate rows with the task's model kind; an exception of the model is a failed evaluation."""
    t0 = time.perf_counter()
    try:
        kind, state = prepared(task)
        return kind.evaluate_rows(state, task, rows)
    except Exception as exc:  # noqa: BLE001 - a model failure is data, not a crash
        if len(rows) == 1:
            return [_failed(task, exc, t0)]
    out = []  # a batch that raised: each row alone, so the failure is that of its row
    for r in rows:
        out.extend(evaluate_rows(task, [r]))
    return out


def evaluate(task: Mapping, x: Sequence[float], careful: bool = False, sample: int = -1) -> Evaluation:
    """Evaluate the study's model at the uncertain inputs ``x`` (column order of the study).

    Exceptions raised by the model are returned as a failed evaluation with
    the exception as its reason (one line).
    """
    t0 = time.perf_counter()
    try:
        row = _row(task, sample, x, careful=careful)
    except Exception as exc:  # noqa: BLE001
        return _failed(task, exc, t0)
    return evaluate_rows(task, [row])[0]


def _segments(todo: Sequence[int], block: int, n: int) -> list[tuple[int, int, list[int]]]:
    """``(lo, hi, positions)``: runs of consecutive blocks holding the samples ``todo`` (sorted).

    Blocks of one sample are never joined: each sample is written as soon as
    it is evaluated, so a lost worker loses at most the sample it was running.
    """
    out: list[tuple[int, int, list[int]]] = []
    for pos, i in enumerate(todo):
        b = i // block
        if out and block > 1 and b * block <= out[-1][1]:
            out[-1] = (out[-1][0], min((b + 1) * block, n), out[-1][2] + [pos])
        else:
            out.append((b * block, min((b + 1) * block, n), [pos]))
    return out


def _fresh_rows(arrays: Mapping, n: int, q: int) -> dict:
    rows = {}
    for k in arrays:
        dtype, fill, _ = _store.SAMPLE_ARRAYS[k]
        shape = (n, q) if k == "y" else (n,)
        rows[k] = np.full(shape, fill, dtype=object if dtype is str else dtype)
    return rows


def _evaluate_with_retry(task: Mapping, rows: Sequence[tuple[int, Sequence[float]]]):
    """Evaluate ``(sample, x)`` rows; a failed one again with ``careful=True`` where the kind retries.

    Returns ``[(evaluation, attempts, seconds)]`` in the order of ``rows``.
    """
    retry = get_kind(task["model"]).careful_retry
    t0 = time.perf_counter()
    evs = evaluate_rows(task, [_row(task, i, x) for i, x in rows])
    out = []
    for (i, x), ev in zip(rows, evs):
        attempts, wall = 1, ev.wall_time
        if not ev.converged:
            log.warning("sample %d attempt 1 failed: %s", i, ev.reason)
            if retry:
                t1 = time.perf_counter()
                ev = evaluate_rows(task, [_row(task, i, x, attempt=2, careful=True)])[0]
                attempts, wall = 2, wall + (time.perf_counter() - t1)
                if not ev.converged:
                    log.warning("sample %d attempt 2 failed: %s", i, ev.reason)
        out.append((ev, attempts, wall))
    if len(rows) == 1:  # one row: its time includes the model's preparation, as before
        ev, attempts, _ = out[0]
        out[0] = (ev, attempts, time.perf_counter() - t0)
    return out


def run_batch(task: Mapping, todo: Sequence[int], x: Sequence[Sequence[float]]) -> dict:
    """The Dask task of a batch: evaluate the samples ``todo`` (inputs ``x``) and record them, in this order
    (sorted, unless each sample has its own block).

    The batch owns the whole blocks that hold its samples (the driver never
    gives one block to two tasks), so it reads, updates and writes each run of
    consecutive blocks with one write per array: first ``status = running``,
    then, after every evaluation, the data and ``status`` last. A sample the
    store already records as ok is skipped (never recomputed). A worker killed
    mid-batch has written no result of the batch; its samples stay not done.

    Returns ``{"n", "ok", "failed" (sample -> reason), "skipped", "eval_time",
    "task_time"}`` (times in s; ``n`` samples evaluated). A store that cannot be
    written or read (full, read-only, deleted: OSError or StoreError) is
    reported, not raised, as ``{"store_error": reason, ...}``; the batch's
    samples then stay not done, and the driver stops the run.
    """
    from lvuq.errors import StoreError

    t_task = time.perf_counter()
    try:
        return _run_batch(task, todo, x, t_task)
    except (OSError, StoreError) as exc:
        reason = (exc.strerror or str(exc)) if isinstance(exc, OSError) else str(exc)
        log.warning("batch of %d samples: the store failed: %s", len(todo), reason)
        return {"n": 0, "ok": 0, "failed": {}, "skipped": 0, "eval_time": 0.0,
                "task_time": time.perf_counter() - t_task, "store_error": reason}


def _run_batch(task: Mapping, todo: Sequence[int], x: Sequence[Sequence[float]], t_task: float) -> dict:
    store_path, name, n = task["store"], task["study"], task["n_samples"]
    arrays, block = _store.worker_arrays(store_path, name, n, writing=False)
    worker = worker_identity()
    run = int(task.get("run", -1))
    q = len(task["qois"])
    todo = [int(i) for i in todo]
    plans = []
    skipped = 0
    for lo, hi, positions in _segments(todo, block, n):
        status = np.asarray(arrays["status"][lo:hi])
        compute = [p for p in positions if status[todo[p] - lo] != _store.OK]
        skipped += len(positions) - len(compute)
        if not compute:
            continue
        if not plans:
            _store.worker_arrays(store_path, name, n)  # StoreError unless the live layout
        rows = _fresh_rows(arrays, hi - lo, q) if len(compute) == hi - lo else _store.read_rows(arrays, lo, hi)
        rows["status"] = status.copy()
        running = status.copy()
        running[[todo[p] - lo for p in compute]] = _store.RUNNING
        arrays["status"][lo:hi] = running
        plans.append((lo, hi, compute, rows))
    out = {"n": 0, "ok": 0, "failed": {}, "skipped": skipped, "eval_time": 0.0}
    for lo, hi, compute, rows in plans:
        results = _evaluate_with_retry(task, [(todo[p], x[p]) for p in compute])
        for p, (ev, attempts, wall) in zip(compute, results):
            i, j = todo[p], todo[p] - lo
            stop_point("worker.evaluated")
            rows["y"][j] = ev.y
            rows["error"][j] = ev.reason
            rows["wall_time"][j] = wall
            rows["newton_iterations"][j] = ev.newton_iterations
            rows["attempts"][j] = attempts
            for k, v in (("run", run), ("worker", worker), ("finished_at", time.time())):
                if k in rows:
                    rows[k][j] = v
            rows["status"][j] = _store.OK if ev.converged else _store.FAILED
            out["n"] += 1
            out["eval_time"] += wall
            if ev.converged:
                out["ok"] += 1
            else:
                out["failed"][i] = ev.reason
        _store.write_rows(arrays, lo, hi, rows, block=block, study_dir=Path(store_path) / name)
    out["task_time"] = time.perf_counter() - t_task
    return out


def run_sample(task: Mapping, i: int, x: Sequence[float]) -> dict:
    """One sample as a batch of one (:func:`run_batch`).

    Returns ``{"i", "status": "ok" | "failed" | "skipped", "wall_time", "error"}``;
    "skipped" means the store already records the sample as ok.
    """
    res = run_batch(task, [i], [x])
    status = "skipped" if res["skipped"] else ("ok" if res["ok"] else "failed")
    return {"i": i, "status": status, "wall_time": res["eval_time"], "error": res["failed"].get(i, "")}

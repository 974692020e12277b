"""Helpers of the tests (plain functions; the fixtures are in conftest.py).

Study files and CLI subprocesses for the sweep tests, and a small study store
written with zarr directly, following docs/store.md (format 1), independent
of lvuq.sweep, for the analysis tests.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from lvuq.sweep.samples import unit_points
from lvuq.uq.distributions import to_inputs
from lvuq.uq.pce import n_terms

# Two solves of the same problem agree to this in their QoIs, not bit for bit: Newton stops at a residual of
# 1e-9 of its start, and which iterate it stops at depends on the start (warm starts, load paths) and on when
# the linear solver refactors, a timed balance; 1.1e-10 measured between two solves of the same map
SOLVE_RTOL = 1e-8

ENV1 = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def write_study(folder: Path, name: str = "ish", model: str = "ishigami", model_opts: str = "",
                design: str = "orders = [1, 2]\noversampling = [1, 2]\nvalidation = 4\nqmc = 6",
                extra: str = "", filename: str | None = None) -> Path:
    """Write a study file into folder and return its path."""
    folder.mkdir(parents=True, exist_ok=True)
    text = f'[study]\nname = "{name}"\nmodel = "{model}"\n\n[model]\n{textwrap.dedent(model_opts)}\n\n' \
           f'{textwrap.dedent(extra)}\n\n[design]\n{textwrap.dedent(design)}\n'
    path = folder / (filename or f"{name}.toml")
    path.write_text(text)
    return path


def ishigami_y(x: np.ndarray, a: float = 7.0, b: float = 0.1) -> np.ndarray:
    """Independent evaluation of the Ishigami function (not lvuq's)."""
    x1, x2, x3 = x[:, 0], x[:, 1], x[:, 2]
    return np.sin(x1) + a * np.sin(x2) ** 2 + b * x3**4 * np.sin(x1)


def cli_env() -> dict:
    """Environment for `python -m lvuq.cli` subprocesses."""
    return dict(os.environ, **ENV1)


def run_cli(*args: str, timeout: float = 120, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run `python -m lvuq.cli ARGS` to completion (``env``: added to :func:`cli_env`)."""
    return subprocess.run([sys.executable, "-m", "lvuq.cli", *args], capture_output=True, text=True,
                          env=dict(cli_env(), **(env or {})), timeout=timeout)


def store_rows(store: Path, study: str) -> dict:
    """x, y, role, role_index, status of a study as numpy arrays."""
    from lvuq.sweep.store import read_arrays

    return read_arrays(store, study, ["x", "y", "role", "role_index", "status", "finished_at", "attempts"])


def call_counts(folder: Path) -> dict[int, int]:
    """sample -> number of evaluations recorded in a call_log folder."""
    if not folder.is_dir():
        return {}
    return {int(p.stem): len(p.read_text().splitlines()) for p in folder.glob("*.log")}


ROLE_CODES = {"collocation": 0, "validation": 1, "qmc": 2}


def design_samples(inputs: Sequence[dict], orders: Sequence[int], oversampling: Sequence[float],
                   validation: int, qmc: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x (n, d), role (n,), role_index (n,) of a design like lvuq.workflow.design's."""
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
               failed: Sequence[int] = (), pending: Sequence[int] = (), model_name: str = "ishigami",
               correction: dict | None = None, design: dict | None = None, model_options: dict | None = None) -> Path:
    """Write a complete study group to a Zarr v3 store at ``path``.

    ``model(x (n, d)) -> (n,) or (n, q)``; sample numbers in ``failed`` are
    recorded as failed (y NaN, a reason), those in ``pending`` as not done.
    ``correction``: the study's ``[correction]`` table (a multi-fidelity study); ``design``:
    more ``[design]`` keys (e.g. ``surrogates``); ``model_options``: the ``[model]`` table.
    """
    import zarr
    from zarr.storage import LocalStore

    x, role, role_index = design_samples(inputs, orders, oversampling, validation, qmc)
    n, q = x.shape[0], len(qois)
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
                       "validation": validation, "qmc": qmc, **(design or {})}}
    if model_options is not None:
        spec["model"] = dict(model_options)
    if correction is not None:
        spec["correction"] = dict(correction)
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


# ------------------------------------------------------------------ stop points (lvuq.stophook)
def stop_env(folder: Path, spec: str, **extra: str) -> dict:
    """Environment of a CLI subprocess that stops at the points ``spec`` (``LVUQ_TEST_STOP_AT``),
    with its marker files in ``folder`` (created). The functions below name a point as in ``spec``
    (``NAME`` or ``NAME#N``)."""
    folder.mkdir(parents=True, exist_ok=True)
    return dict(cli_env(), LVUQ_TEST_STOP_AT=spec, LVUQ_TEST_STOP_DIR=str(folder), **extra)


def _marker(point: str) -> str:
    """The marker name of a point: ``NAME`` for its first passage (``NAME`` or ``NAME#1``), else ``NAME#N``."""
    return point[:-2] if point.endswith("#1") else point


def wait_reached(folder: Path, point: str, proc: subprocess.Popen | None = None, timeout: float = 180) -> int:
    """Wait until a process paused at ``point`` (returns its pid); fails if ``proc`` ends first.

    The timeout only keeps a broken run from hanging the suite: the wait is for an event."""
    import time

    marker = folder / f"{_marker(point)}.reached"
    t0 = time.monotonic()
    while not marker.is_file() or not marker.read_text().strip():
        if proc is not None and proc.poll() is not None:
            out = proc.stderr.read() if proc.stderr else ""
            raise AssertionError(f"the process ended (rc {proc.returncode}) before it reached {point}: {out}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"no process reached {point} in {timeout} s")
        time.sleep(0.01)
    return int(marker.read_text())


def go_on(folder: Path, point: str) -> None:
    """Let the process paused at ``point`` continue."""
    (folder / f"{_marker(point)}.go").write_text("")


def fired(folder: Path, point: str) -> int | None:
    """The pid of the process in which ``point`` fired (None if it did not)."""
    marker = folder / f"{_marker(point)}.fired"
    return int(marker.read_text()) if marker.is_file() else None


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL a process started with ``start_new_session=True`` and everything it started
    (its LocalCluster's nannies and workers), reap it and wait until none of them is left."""
    import signal

    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(30)
    wait_group_gone(proc.pid)


def wait_group_gone(pgid: int, timeout: float = 30) -> None:
    """SIGKILL every process of group ``pgid`` (a killed driver's orphaned workers) and wait until
    none is left running (zombies count as gone)."""
    import signal
    import time

    import psutil

    t0 = time.monotonic()
    while True:
        alive = []
        for p in psutil.process_iter(["status"]):
            try:
                if os.getpgid(p.pid) == pgid and p.info["status"] != psutil.STATUS_ZOMBIE:
                    alive.append(p)
            except (ProcessLookupError, psutil.Error):
                continue
        if not alive:
            return
        for p in alive:
            try:
                os.kill(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"processes of group {pgid} still alive after {timeout} s: {alive}")
        time.sleep(0.05)


def wait_idle(address: str, timeout: float = 120) -> None:
    """Wait until no task is queued or running on the cluster at ``address`` (e.g. the tasks a
    killed driver left in flight have finished), so that the store no longer changes."""
    import time

    from distributed import Client

    def busy(dask_worker) -> int:
        s = dask_worker.state
        return len(s.executing) + len(s.ready) + len(s.long_running) + len(s.constrained)

    t0 = time.monotonic()
    with Client(address, set_as_default=False) as c:
        while sum(c.run(busy).values()) or any(c.processing().values()):
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"the cluster at {address} is still busy after {timeout} s")
            time.sleep(0.05)


def leftovers(store: Path) -> list[str]:
    """Files and folders a crash may leave that a finished, recovered store must not hold:
    temporary files of atomic writes, scratch copies, staging groups and their merged remains."""
    out = []
    for top, dirs, files in os.walk(store):
        out += [os.path.join(top, f) for f in files if f.endswith(".partial") or "lvuq-tmp" in f]
        out += [os.path.join(top, d) for d in dirs if d in ("_compacting", "_live") or d.startswith("_live.merged")
                or d.startswith("tmp-")]
    return out

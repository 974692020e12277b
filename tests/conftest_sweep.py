"""Shared helpers and fixtures of the sweep tests (study files, clusters).

Imported explicitly by tests/test_{studyfile,design,store,runner,resume,query}.py
(``from conftest_sweep import ...``); not a pytest conftest, so fixtures are
module-scoped per importing module.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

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


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run `python -m lvuq.cli ARGS` to completion."""
    return subprocess.run([sys.executable, "-m", "lvuq.cli", *args], capture_output=True, text=True,
                          env=cli_env(), timeout=timeout)


@pytest.fixture(scope="module")
def cluster_address():
    """A LocalCluster of 2 worker processes, 1 thread each, for the whole test module."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      env=dict(ENV1)) as lc:
        yield lc.scheduler_address


def store_rows(store: Path, study: str) -> dict:
    """x, y, role, role_index, status of a study as numpy arrays."""
    from lvuq.sweep.store import read_arrays

    return read_arrays(store, study, ["x", "y", "role", "role_index", "status", "finished_at", "attempts"])


def call_counts(folder: Path) -> dict[int, int]:
    """sample -> number of evaluations recorded in a call_log folder."""
    if not folder.is_dir():
        return {}
    return {int(p.stem): len(p.read_text().splitlines()) for p in folder.glob("*.log")}

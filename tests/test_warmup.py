"""Worker warm-up: the first task builds and primes the forward map; a second one finds it built."""

from __future__ import annotations

from pathlib import Path

import pytest

from lvuq.models.registry import prepared_states
from lvuq.sweep import models
from lvuq.sweep.warmup import warm_up
from lvuq.workflow.studyfile import load_study

MESH = Path(__file__).resolve().parents[1] / "meshes" / "lv-coarse.msh"


@pytest.fixture
def lv_task(tmp_path):
    study = tmp_path / "lv.toml"
    study.write_text(f'[study]\nname = "w"\nmodel = "lv"\n[model]\nmesh = "{MESH}"\n'
                     '[inputs.C]\ndistribution = "lognormal"\nmean = 1.1\nstd = 0.165\n'
                     '[fixed]\nK = 12.0\n[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n')
    models.clear_caches()
    yield models.task_spec(load_study(study), tmp_path / "s.zarr", 4)
    models.clear_caches()


def test_warm_up_builds_solves_and_leaves_the_warm_start(lv_task):
    first = warm_up(lv_task)
    assert first["model"] == "lv" and first["built"] and first["converged"], first
    states = prepared_states()
    assert len(states) == 1
    (key, state), = states.items()
    starts = state.starts
    assert starts.fallback is not None and len(starts) == 0
    # the first sample of this worker starts from the nominal solution (fixed K = 12, the other means)
    ev = models.evaluate(lv_task, [1.1])
    assert ev.converged and ev.newton_iterations <= 4 and len(starts) == 1
    again = warm_up(lv_task)
    assert not again["built"] and "error" not in again  # an earlier study or warm-up built it


def test_warm_up_reports_a_broken_model_as_data(lv_task):
    broken = dict(lv_task, options=dict(lv_task["options"], mesh=str(MESH.with_name("missing.msh"))))
    out = warm_up(broken)
    assert out["built"] is False and "missing.msh" in out["error"]


def test_warm_up_of_an_analytic_model_builds_nothing():
    out = warm_up({"model": "ishigami", "options": {"a": 7.0, "b": 0.1}})
    assert out["model"] == "ishigami" and out["built"] is False and "error" not in out


def test_the_nearest_earlier_solution_starts_the_next_sample(lv_task):
    """Of two earlier samples the nearer one is the warm start: fewer Newton updates than from the farther."""
    for c in (1.5, 0.8):
        assert models.evaluate(lv_task, [c]).converged
    near = models.evaluate(lv_task, [1.45])  # starts from C = 1.5, not from the last one, C = 0.8
    models.clear_caches()
    assert models.evaluate(lv_task, [0.8]).converged
    far = models.evaluate(lv_task, [1.45])  # only C = 0.8 kept
    assert near.converged and far.converged
    assert near.newton_iterations < far.newton_iterations
    assert near.y == pytest.approx(far.y, rel=1e-8)


def test_a_worker_keeps_the_prepared_states_used_last():
    """A worker of a kept cluster sees many studies: it keeps KEEP_PREPARED states, the least recently
    used dropped first."""
    from lvuq.models import clear_prepared, prepared
    from lvuq.models.registry import KEEP_PREPARED

    clear_prepared()
    tasks = [{"model": "ishigami", "options": {"a": 7.0 + k}} for k in range(KEEP_PREPARED + 2)]
    try:
        for t in tasks[:KEEP_PREPARED]:
            prepared(t)
        first = prepared(tasks[0])[1]  # used again: now the most recent
        prepared(tasks[KEEP_PREPARED])  # one too many: tasks[1] goes
        keys = list(prepared_states())
        assert len(keys) == KEEP_PREPARED
        assert ("ishigami", repr(sorted(tasks[1]["options"].items()))) not in keys
        assert prepared(tasks[0])[1] is first  # kept, not rebuilt
    finally:
        clear_prepared()


def test_a_state_prepared_for_any_thread_goes_to_the_first_thread_that_asks(monkeypatch):
    """What the workers' fork server primes (base.for_any_thread) is taken by the worker thread that runs the
    tasks; a second thread builds its own, as before."""
    import threading

    from lvuq.models import base, registry

    class PerThread(base.ModelKind):
        name = "per-thread-test"

        def prepare(self, task):
            return object()

        def prepare_key(self, task):
            return (self.name, base.thread_slot())

    monkeypatch.setitem(registry.MODELS, PerThread.name, PerThread())
    task = {"model": PerThread.name, "options": {}}
    registry.clear_prepared()
    with base.for_any_thread():
        _, primed = registry.prepared(task)
    assert list(prepared_states()) == [(PerThread.name, base.ANY_THREAD)]
    got, asked, done = {}, {name: threading.Event() for name in ("first", "second")}, threading.Event()

    def ask(name):
        got[name] = registry.prepared(task)[1]
        asked[name].set()
        done.wait(30)  # alive until both asked: a thread's identity is reused once it has ended

    threads = [threading.Thread(target=ask, args=(name,)) for name in ("first", "second")]
    threads[0].start()
    assert asked["first"].wait(30)
    threads[1].start()
    assert asked["second"].wait(30)
    done.set()
    for t in threads:
        t.join()
    assert got["first"] is primed and got["second"] is not primed
    assert registry.prepared(task)[1] is not primed  # this thread's own, not the one handed over
    assert (PerThread.name, base.ANY_THREAD) not in prepared_states()
    registry.clear_prepared()


def _warm_up_docs(study: Path, store: Path, env: dict | None = None) -> list[str]:
    """`lvuq -vv run STUDY --no-analysis` (``env`` added to its environment): the workers' warm-up documents
    as the driver logs them."""
    from helpers import run_cli

    proc = run_cli("-vv", "run", str(study), "--store", str(store), "--no-analysis", timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [line.split("warm-up of a worker: ", 1)[1] for line in proc.stderr.splitlines()
            if "warm-up of a worker: " in line]


def test_lvuq_run_primes_the_model_once_in_the_workers_fork_server(tmp_path):
    """`lvuq run STUDY` on a cluster of its own: the workers begin with the model built and primed by their
    fork server (their warm-up builds nothing), and the QoIs are those of spawned workers that warm up
    themselves."""
    import numpy as np

    from helpers import SOLVE_RTOL, store_rows

    study = tmp_path / "lv.toml"
    study.write_text(f'[study]\nname = "p"\nmodel = "lv"\n[model]\nmesh = "{MESH}"\n'
                     '[inputs.C]\ndistribution = "lognormal"\nmean = 1.1\nstd = 0.165\n'
                     '[inputs.bff]\ndistribution = "normal"\nmean = 6.6\nstd = 0.99\n'
                     '[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n')
    runs = {}
    for label, extra in (("forked", {}), ("spawned", {"LVUQ_WORKER_FORK": "0"})):
        store = tmp_path / f"{label}.zarr"
        docs = _warm_up_docs(study, store, extra)
        assert len(docs) == 2, docs
        runs[label] = (docs, store_rows(store, "p"))
    forked, spawned = runs["forked"][0], runs["spawned"][0]
    assert all("'built': False" in d and "error" not in d for d in forked), forked
    assert all("'built': True" in d and "'converged': True" in d for d in spawned), spawned
    y_forked, y_spawned = runs["forked"][1]["y"], runs["spawned"][1]["y"]
    assert y_forked.shape == y_spawned.shape and np.all(np.isfinite(y_forked))
    np.testing.assert_allclose(y_forked, y_spawned, rtol=SOLVE_RTOL)


def test_a_users_model_is_not_primed_in_the_fork_server(tmp_path):
    """A user's module may start threads when imported: the fork server leaves it to the workers, which
    import and build it after their fork."""
    (tmp_path / "usermodel.py").write_text("def model(a, b):\n    return {'y': a + 2.0 * b}\n")
    study = tmp_path / "u.toml"
    study.write_text('[study]\nname = "u"\nmodel = "python"\n[model]\nfunction = "usermodel:model"\nqois = ["y"]\n'
                     '[inputs.a]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n'
                     '[inputs.b]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n'
                     '[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n')
    docs = _warm_up_docs(study, tmp_path / "u.zarr")
    assert len(docs) == 2 and all("'built': True" in d for d in docs), docs

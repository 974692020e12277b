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

"""User models: a Python function and an external program as a study's model, on a real LocalCluster.

The function model is Ishigami written as a user module next to the study file
(its Sobol indices known exactly); the command model is a small script that
reads the inputs' JSON and writes the QoIs' JSON, with faults switched on per
sample by a file beside it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import cli_env, run_cli
from lvuq.cli import main
from lvuq.models.analytic import ishigami_exact
from lvuq.sweep import store as st
from lvuq.workflow.run import run_study

UNIFORM = "\n".join(f'[inputs.x{i}]\ndistribution = "uniform"\nlower = -3.141592653589793\n'
                    f"upper = 3.141592653589793\n" for i in (1, 2, 3))

ISHIGAMI_MODULE = '''
import math

def ishigami(x1, x2, x3, a=7.0, b=0.1):
    return {"y": math.sin(x1) + a * math.sin(x2) ** 2 + b * x3 ** 4 * math.sin(x1)}
'''

#: The command model: sample i behaves as faults.json says ("exit", "sleep", "nan"), else computes
#: y = x1 + 2 x2 and the vector v = [x1, x2, x1 x2]; every finished run appends "<sample>" to calls.txt.
#: While the file "pause" exists, a run waits (and writes "<sample>" to paused/) before it finishes.
SCRIPT = r'''
import json, math, os, sys, time
here = os.path.dirname(os.path.abspath(__file__))
sample = os.environ["LVUQ_SAMPLE"]
x = json.load(open(sys.argv[1]))
faults = json.load(open(os.path.join(here, "faults.json"))) if os.path.exists(os.path.join(here, "faults.json")) else {}
what = faults.get(sample, "")
if what == "exit":
    print("model diverged at step 7", file=sys.stderr)
    sys.exit(3)
if what == "sleep":
    time.sleep(60)
time.sleep(float(os.environ.get("SIM_DELAY", "0")))
while os.path.exists(os.path.join(here, "pause")):
    os.makedirs(os.path.join(here, "paused"), exist_ok=True)
    open(os.path.join(here, "paused", sample), "w").close()
    time.sleep(0.05)
y = float("nan") if what == "nan" else x["x1"] + 2 * x["x2"]
json.dump({"y": y, "v": [x["x1"], x["x2"], x["x1"] * x["x2"]]}, open(sys.argv[2], "w"))
with open(os.path.join(here, "calls.txt"), "a") as f:
    f.write(sample + "\n")
'''

COMMAND_STUDY = '''
[study]
name = "cmd"
model = "command"

[model]
command = ["{python}", "sim.py", "{{inputs}}", "{{outputs}}"]
qois = ["y", {{name = "v", size = 3}}]
timeout = {timeout}
{extra}

[inputs.x1]
distribution = "normal"
mean = 1.0
std = 0.5

[inputs.x2]
distribution = "uniform"
lower = 0.0
upper = 1.0

[design]
orders = [2]
oversampling = [1]
validation = {validation}
qmc = {qmc}
'''


def _command_study(folder: Path, timeout: float = 5.0, extra: str = "", validation: int = 3, qmc: int = 4) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sim.py").write_text(SCRIPT)
    path = folder / "cmd.toml"
    path.write_text(COMMAND_STUDY.format(python=sys.executable, timeout=timeout, extra=extra,
                                         validation=validation, qmc=qmc))
    return path


def _calls(folder: Path) -> list[int]:
    f = folder / "calls.txt"
    return sorted(int(s) for s in f.read_text().split()) if f.is_file() else []


def test_function_model_gives_the_ishigami_indices(tmp_path, cluster_address):
    """Ishigami as a user module next to the study file: Sobol indices, mean and variance to 1e-2."""
    (tmp_path / "usermodel.py").write_text(ISHIGAMI_MODULE)
    study = tmp_path / "ish.toml"
    study.write_text('[study]\nname = "ish-user"\nmodel = "python"\n[model]\nfunction = "usermodel:ishigami"\n'
                     'qois = ["y"]\n[model.options]\na = 7.0\nb = 0.1\n' + UNIFORM
                     + "[design]\norders = [10]\noversampling = [2]\nvalidation = 50\nqmc = 0\n")
    out = run_study(study, store=tmp_path / "s.zarr", scheduler=cluster_address, report_dir=tmp_path / "rep")
    assert out["counts"]["ok"] == out["n_samples"] and not out["failed"]
    a, exact = out["analysis"]["y"], ishigami_exact(7.0, 0.1)
    # measured: |error| <= 2e-3 for every index at order 10 with 572 collocation points
    assert a["mean"] == pytest.approx(exact["mean"], abs=1e-2)
    assert a["std"] ** 2 == pytest.approx(exact["variance"], rel=1e-2)
    for x in ("x1", "x2", "x3"):
        assert a["sobol_main"][x] == pytest.approx(exact["main"][x], abs=1e-2), x
        assert a["sobol_total"][x] == pytest.approx(exact["total"][x], abs=1e-2), x


def test_vector_qoi_of_known_mean_and_variance(tmp_path, cluster_address):
    """v_k = k x1 + x2 (x1 ~ N(1, 0.5^2), x2 ~ U(0, 1)): mean k + 1/2, variance k^2/4 + 1/12, per component."""
    (tmp_path / "vec.py").write_text("def f(x1, x2):\n    return {'v': [k * x1 + x2 for k in range(5)]}\n")
    study = tmp_path / "vec.toml"
    study.write_text('[study]\nname = "vec"\nmodel = "python"\n[model]\nfunction = "vec:f"\n'
                     'qois = [{name = "v", size = 5}]\n[inputs.x1]\ndistribution = "normal"\nmean = 1.0\nstd = 0.5\n'
                     '[inputs.x2]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n'
                     "[design]\norders = [1]\noversampling = [2]\nvalidation = 5\nqmc = 0\n")
    out = run_study(study, store=tmp_path / "s.zarr", scheduler=cluster_address, report_dir=tmp_path / "rep")
    an = out["analysis"]
    assert [k for k in an if k.startswith("v[")] == [f"v[{k}]" for k in range(5)]
    for k in range(5):
        a = an[f"v[{k}]"]
        assert a["mean"] == pytest.approx(k + 0.5, abs=1e-10)
        assert a["std"] ** 2 == pytest.approx(k * k / 4 + 1 / 12, rel=1e-10)
        assert a["sobol_main"]["x1"] == pytest.approx((k * k / 4) / (k * k / 4 + 1 / 12), abs=1e-10)
    g = st.open_study(tmp_path / "s.zarr", "vec")
    assert g["y"].shape == (out["n_samples"], 5)
    assert g.attrs["qoi_sizes"] == {"v": 5}
    # the report plots the vector QoI along its components
    assert (Path(out["report"]).parent / "vector-v.png").is_file()


def test_command_model_failures_are_kept_and_retried(tmp_path, cluster_address):
    """Exit 3, a run past its timeout and a NaN QoI fail with their reasons; the rest is done;
    ``--retry-failed`` after fixing the script completes the study."""
    folder = tmp_path / "case"
    study = _command_study(folder, timeout=2.0)
    (folder / "faults.json").write_text(json.dumps({"1": "exit", "4": "sleep", "6": "nan"}))
    store = tmp_path / "s.zarr"
    out = run_study(study, store=store, scheduler=cluster_address, analysis=False)
    n = out["n_samples"]
    assert out["counts"] == {"pending": 0, "running": 0, "ok": n - 3, "failed": 3}
    err = st.read_arrays(store, "cmd", ["error"])["error"]
    assert "exit code 3" in err[1] and "model diverged at step 7" in err[1]
    assert "timed out after 2 s" in err[4]
    assert "QoI y is not finite" in err[6]
    kept = sorted(p.name for p in (store / "cmd" / "workdirs").iterdir())
    assert kept == ["1-1", "4-1", "6-1"]  # workdir_keep = "failed": only the failed samples' folders
    assert (store / "cmd" / "workdirs" / "1-1" / "stderr.txt").read_text().strip() == "model diverged at step 7"
    (folder / "faults.json").unlink()  # the fix
    res = run_cli("run", str(study), "--store", str(store), "--scheduler", cluster_address, "--retry-failed",
                  "--no-analysis")
    assert res.returncode == 0, res.stderr
    assert "3 of " in res.stderr
    status = st.read_status(store, "cmd")
    assert (status == st.OK).all()
    y = st.read_arrays(store, "cmd", ["x", "y"])
    assert np.allclose(y["y"][:, 0], y["x"][:, 0] + 2 * y["x"][:, 1], rtol=1e-15)
    assert np.allclose(y["y"][:, 3], y["x"][:, 0] * y["x"][:, 1], rtol=1e-15)
    # each finished once, the NaN sample twice (its command finished both times), the others only now
    assert _calls(folder) == sorted([*range(n), 6])


def test_command_model_resumes_after_driver_sigkill_running_each_sample_once(tmp_path):
    """SIGKILL of the driver mid-study (commands paused at a barrier, so none is half-recorded), then
    resume: every sample's command finished exactly once, counted by the file the script appends to."""
    import psutil

    folder = tmp_path / "case"
    study = _command_study(folder, validation=4, qmc=10)
    store = tmp_path / "s.zarr"
    cmd = [sys.executable, "-m", "lvuq.cli", "run", str(study), "--store", str(store), "--no-analysis",
           "--workers", "2"]
    proc = subprocess.Popen(cmd, env=dict(cli_env(), SIM_DELAY="0.05"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(_calls(folder)) < 5:
            assert time.monotonic() < deadline and proc.poll() is None, "no progress"
            time.sleep(0.02)
        (folder / "pause").touch()  # the runs in flight wait at the barrier; none can finish now
        deadline = time.monotonic() + 30
        while len(list((folder / "paused").glob("*"))) < 2 if (folder / "paused").exists() else True:
            assert time.monotonic() < deadline, "commands did not reach the barrier"
            time.sleep(0.02)
        children = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        gone, alive = psutil.wait_procs(children, timeout=20)  # workers and their commands die with it
        for c in alive:
            c.kill()
        assert not alive, [c.cmdline() for c in alive]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    done_before = _calls(folder)
    status = st.read_status(store, "cmd")
    assert 5 <= len(done_before) < status.size
    (folder / "pause").unlink()
    res = run_cli("run", str(study), "--store", str(store), "--no-analysis", "--workers", "2", timeout=180)
    assert res.returncode == 0, res.stderr
    assert (st.read_status(store, "cmd") == st.OK).all()
    assert _calls(folder) == list(range(status.size))  # every sample exactly once


@pytest.mark.parametrize("case, model, expect", [
    ("import", 'function = "nomodule:f"\nqois = ["y"]', "model.function = 'nomodule:f': cannot import module"),
    ("attr", 'function = "math:nothing"\nqois = ["y"]', "module 'math' has no attribute 'nothing'"),
    ("twice", 'function = "math:hypot"\nqois = ["y", "y"]', "QoI 'y' is declared twice"),
    ("unknown", 'function = "math:hypot"\nqois = ["y"]\nfunktion = 1', "model.funktion = 1: unknown key"),
    ("exe", 'command = ["no-such-program-xyz", "{inputs}"]\nqois = ["y"]', "executable not found"),
    ("placeholder", 'command = ["python3", "{input}"]\nqois = ["y"]', "unknown placeholder {input}"),
    ("noqois", 'function = "math:hypot"', "model.qois = <missing>"),
])
def test_bad_user_models_are_refused_in_one_line_with_nothing_written(tmp_path, capsys, case, model, expect):
    kind = "command" if "command" in model else "python"
    study = tmp_path / "bad.toml"
    study.write_text(f'[study]\nname = "bad"\nmodel = "{kind}"\n[model]\n{model}\n'
                     '[inputs.x]\ndistribution = "normal"\nmean = 0.0\nstd = 1.0\n')
    store = tmp_path / "s.zarr"
    code = main(["run", str(study), "--store", str(store)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and str(study) in err and expect in err, err
    assert not store.exists()


def test_dry_run_evaluates_one_sample_of_a_user_model_in_process(tmp_path, capsys):
    (tmp_path / "m.py").write_text("def f(x):\n    return {'y': 3 * x}\n")
    study = tmp_path / "m.toml"
    study.write_text('[study]\nname = "m"\nmodel = "python"\n[model]\nfunction = "m:f"\nqois = ["y"]\n'
                     '[inputs.x]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n'
                     "[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 0\n")
    store = tmp_path / "s.zarr"
    assert main(["run", str(study), "--store", str(store), "--dry-run"]) == 0
    out = capsys.readouterr()
    rows = json.loads(out.out)
    assert f"y = {3 * rows[0]['x']:.6g}" in out.err
    assert not store.exists()


def test_shipped_examples_run(tmp_path, cluster_address):
    """workflows/examples: the Python-function and the command model, as shipped."""
    root = Path(__file__).resolve().parents[1] / "workflows" / "examples"
    fn = run_study(root / "python-model.toml", store=tmp_path / "s.zarr", scheduler=cluster_address,
                   report_dir=tmp_path / "r1")
    assert fn["counts"]["ok"] == fn["n_samples"]
    exact = ishigami_exact(7.0, 0.1)
    assert fn["analysis"]["y"]["sobol_total"]["x3"] == pytest.approx(exact["total"]["x3"], abs=0.05)
    cmd = run_study(root / "command-model.toml", store=tmp_path / "s.zarr", scheduler=cluster_address,
                    report_dir=tmp_path / "r2")
    assert cmd["counts"]["ok"] == cmd["n_samples"]
    # tip deflection P L^3 / (3 E I): at the means, with E in N/cm^2 = kPa / 10 and I = 1/12 cm^4
    x = st.read_arrays(tmp_path / "s.zarr", "example-command", ["x", "y"])
    E, P = x["x"][:, 0] * 0.1, x["x"][:, 1]
    assert np.allclose(x["y"][:, 0], P * 100.0**3 / (3 * E / 12), rtol=1e-12)
    assert np.allclose(x["y"][:, 10], x["y"][:, 0], rtol=0)  # the last station is the tip


def test_correction_between_two_user_models(tmp_path, cluster_address):
    """[correction] with two python models: y_hi = y_lo + 0.1 x is recovered exactly (order-1 discrepancy)."""
    (tmp_path / "fid.py").write_text(textwrap.dedent('''
        def lo(x, z):
            return {"y": x * x + z}
        def hi(x, z):
            return {"y": x * x + z + 0.1 * x}
    '''))
    inputs = ('[inputs.x]\ndistribution = "uniform"\nlower = -1.0\nupper = 1.0\n'
              '[inputs.z]\ndistribution = "normal"\nmean = 0.0\nstd = 1.0\n')
    lo = tmp_path / "lo.toml"
    lo.write_text('[study]\nname = "lo"\nmodel = "python"\n[model]\nfunction = "fid:lo"\nqois = ["y"]\n' + inputs
                  + "[design]\norders = [2]\noversampling = [2]\nvalidation = 10\nqmc = 0\n")
    hi = tmp_path / "hi.toml"
    hi.write_text('[study]\nname = "hi"\nmodel = "python"\n[model]\nfunction = "fid:hi"\nqois = ["y"]\n' + inputs
                  + '[correction]\nlow_fidelity = "lo"\n[design]\norders = [1]\noversampling = [2]\nvalidation = 5\n'
                  "qmc = 0\n")
    store = tmp_path / "s.zarr"
    run_study(lo, store=store, scheduler=cluster_address, report_dir=tmp_path / "r1")
    out = run_study(hi, store=store, scheduler=cluster_address, report_dir=tmp_path / "r2")
    a = out["analysis"]["y"]
    # mean of x^2 + z + 0.1 x: 1/3; variance: var(x^2) + 1 + 0.01 var(x) = 4/45 + 1 + 0.01/3
    assert a["mean"] == pytest.approx(1 / 3, abs=1e-10)
    assert a["std"] ** 2 == pytest.approx(4 / 45 + 1 + 0.01 / 3, rel=1e-10)


def test_adaptive_design_of_a_user_model(tmp_path, cluster_address):
    """An adaptive design (target_error) runs a python model until the target, like a built-in one."""
    (tmp_path / "poly.py").write_text("def f(x, z):\n    return {'y': 1 + x + 0.5 * x * z}\n")
    study = tmp_path / "a.toml"
    study.write_text('[study]\nname = "adapt"\nmodel = "python"\n[model]\nfunction = "poly:f"\nqois = ["y"]\n'
                     '[inputs.x]\ndistribution = "uniform"\nlower = -1.0\nupper = 1.0\n'
                     '[inputs.z]\ndistribution = "normal"\nmean = 0.0\nstd = 1.0\n'
                     "[design]\ntarget_error = 1e-8\nmax_samples = 200\nvalidation = 10\nqmc = 0\n")
    out = run_study(study, store=tmp_path / "s.zarr", scheduler=cluster_address, report_dir=tmp_path / "r")
    a = out["analysis"]["y"]
    assert a["mean"] == pytest.approx(1.0, abs=1e-10)
    assert a["std"] ** 2 == pytest.approx(1 / 3 + 0.25 / 3, rel=1e-8)
    assert out["n_samples"] < 200


def test_vector_study_compacts_queries_and_opens_as_xarray(tmp_path, cluster_address):
    """A vector QoI survives compaction, appears as v[k] columns in queries and as v(sample, v_index) in xarray."""
    from lvuq.sweep.query import open_dataset

    (tmp_path / "vec.py").write_text("def f(x):\n    return {'s': x, 'v': [x, 2 * x, 3 * x]}\n")
    study = tmp_path / "v.toml"
    study.write_text('[study]\nname = "v"\nmodel = "python"\n[model]\nfunction = "vec:f"\n'
                     'qois = ["s", {name = "v", size = 3}]\n[inputs.x]\ndistribution = "normal"\nmean = 2.0\n'
                     "std = 1.0\n[design]\norders = [1]\noversampling = [3]\nvalidation = 2\nqmc = 3\n")
    store = tmp_path / "s.zarr"
    run_study(study, store=store, scheduler=cluster_address, analysis=False)
    before = run_cli("query", "--store", str(store), "--study", "v", "--format", "json")
    assert before.returncode == 0, before.stderr
    assert run_cli("compact", "--store", str(store), "--study", "v").returncode == 0
    after = run_cli("query", "--store", str(store), "--study", "v", "--format", "json")
    rows = json.loads(after.stdout)
    keep = ("sample", "role", "status", "x", "s", "v[0]", "v[1]", "v[2]")  # the data; provenance may differ
    strip = lambda rs: [{k: r[k] for k in keep} for r in rs]  # noqa: E731
    assert strip(rows) == strip(json.loads(before.stdout))
    assert all(r["v[2]"] == pytest.approx(3 * r["x"], rel=1e-15) for r in rows)
    ds = open_dataset(store, "v")
    assert ds["v"].dims == ("sample", "v_index") and ds["v"].shape == (len(rows), 3)
    assert np.allclose(ds["v"].values[:, 1], 2 * ds["x"].values[:, 0])


def test_scan_of_a_command_model(tmp_path, cluster_address):
    """A [scan] over a [fixed] input of a command model: one study per value, each equal to its own run."""
    folder = tmp_path / "case"
    study = _command_study(folder, validation=2, qmc=0)
    text = study.read_text().replace('[inputs.x2]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n',
                                     '[fixed]\nx2 = 0.0\n')
    scan = folder / "scan.toml"
    scan.write_text(text + '\n[scan]\n"fixed.x2" = [0.0, 1.0]\n')
    store = tmp_path / "s.zarr"
    res = run_cli("run", str(scan), "--store", str(store), "--scheduler", cluster_address, timeout=240)
    assert res.returncode == 0, res.stderr
    for x2 in (0.0, 1.0):
        a = st.read_arrays(store, f"cmd-x2-{x2:g}", ["x", "y", "status"])
        assert (a["status"] == st.OK).all()
        assert np.allclose(a["y"][:, 0], a["x"][:, 0] + 2 * x2, rtol=1e-15)


def test_two_studies_with_a_module_of_the_same_name_each_get_their_own(tmp_path, cluster_address):
    """model.py next to two study files, run on the same workers: each study calls its own module."""
    out = {}
    for k in (1, 2):
        folder = tmp_path / f"s{k}"
        folder.mkdir()
        (folder / "model.py").write_text(f"def f(x):\n    return {{'y': {k} * x}}\n")
        study = folder / "m.toml"
        study.write_text(f'[study]\nname = "same{k}"\nmodel = "python"\n[model]\nfunction = "model:f"\nqois = ["y"]\n'
                         '[inputs.x]\ndistribution = "uniform"\nlower = 0.0\nupper = 1.0\n'
                         "[design]\norders = [1]\noversampling = [2]\nvalidation = 0\nqmc = 4\n")
        run_study(study, store=tmp_path / "s.zarr", scheduler=cluster_address, analysis=False)
        out[k] = st.read_arrays(tmp_path / "s.zarr", f"same{k}", ["x", "y", "status"])
    for k, a in out.items():
        assert (a["status"] == st.OK).all()
        assert np.allclose(a["y"][:, 0], k * a["x"][:, 0], rtol=1e-15), k

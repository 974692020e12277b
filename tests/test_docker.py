"""docker/: the compose file and the Dockerfile, read; and, marked ``docker`` (run by .ci/run after the
suite, skipped where no Docker engine starts), the image built and the compose demo run for real."""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path

import pytest
import yaml

from lvuq.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
#: the study of the compose run on a real engine (LVUQ_STUDY): the demo's model and inputs on 32 solves
QUICK_STUDY = ROOT / "workflows" / "demo-quick.toml"


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker" / "compose.yml").read_text())


def _defaults(words: list[str]) -> list[str]:
    """``${VAR:-default}`` in each word replaced by its default, as compose does with VAR unset."""
    return [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", w) for w in words]


def test_compose_file_parses_and_wires_scheduler_workers_driver():
    doc = _compose()
    services = doc["services"]
    assert set(services) == {"scheduler", "worker", "driver"}
    assert services["worker"]["deploy"]["replicas"] == 2
    for name, svc in services.items():
        assert "store:/data" in svc["volumes"], name  # the store on a shared volume
    assert "store" in doc["volumes"]
    sched = services["scheduler"]["command"]
    assert sched[:2] == ["dask", "scheduler"] and "8786" in sched
    worker = services["worker"]["command"]
    assert worker[:3] == ["dask", "worker", "tcp://scheduler:8786"]
    assert worker[worker.index("--nthreads") + 1] == "1"
    # the driver's command is a valid lvuq invocation against that scheduler, on a shipped study: the demo,
    # unless LVUQ_STUDY names another one of the image
    driver = services["driver"]["command"]
    assert driver[0] == "lvuq" and driver[2] == "${LVUQ_STUDY:-workflows/demo.toml}"
    args = build_parser().parse_args(_defaults(driver[1:]))
    assert args.command == "run" and args.scheduler == "tcp://scheduler:8786"
    assert args.store.startswith("/data/") and args.out.startswith("/data/")
    assert args.study == "workflows/demo.toml" and (ROOT / args.study).is_file()
    quick = tomllib.loads(QUICK_STUDY.read_text())
    demo = tomllib.loads((ROOT / args.study).read_text())
    assert quick["model"] == demo["model"] and quick["inputs"] == demo["inputs"]


def test_image_installs_with_the_readme_command():
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    readme = (ROOT / "README.md").read_text()
    main_cmd = re.search(r"^    (python -m pip install -e \. && lvuq run workflows/demo.toml)$", readme, re.M)
    assert main_cmd, "README main command not found"
    install = main_cmd.group(1).split(" && ")[0]
    runs = [line[4:].strip() for line in dockerfile.splitlines() if line.startswith("RUN ")]
    assert install in runs
    # the default base image is Python 3.11 (a build argument: the base may be made from Debian packages)
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim$", dockerfile, re.M)
    assert re.search(r"^FROM \$\{BASE_IMAGE\}$", dockerfile, re.M)
    copied = {shlex.split(line)[1] for line in dockerfile.splitlines() if line.startswith("COPY ")}
    for needed in ("lvuq", "meshes", "workflows", "pyproject.toml"):
        assert needed in copied
        assert (ROOT / needed).exists()
    assert "OMP_NUM_THREADS=1" in dockerfile


# ------------------------------------------------------------------ a real Docker engine
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.docker
def test_compose_demo_on_a_real_engine_equals_a_local_run(tmp_path):
    """`docker-compose -f docker/compose.yml up`: a study on a scheduler and two worker containers, the image
    built from Debian packages and a wheelhouse; the store on the shared volume equals a local run.
    The study is QUICK_STUDY (LVUQ_STUDY): the demo's model, inputs and analysis on 32 solves instead of 180."""
    import contextlib
    import json
    import os
    import subprocess
    import time
    from concurrent.futures import ThreadPoolExecutor

    import dockerengine
    from lvuq.workflow.phases import Phases

    reason = dockerengine.unavailable()
    if reason:
        pytest.skip(reason)
    phases = Phases(origin=time.time())
    log = open(tmp_path / "docker.log", "w")  # every step, each line after the seconds since the start
    stack = contextlib.ExitStack()
    try:
        with phases.phase("engine start"):
            stack.enter_context(dockerengine.engine(tmp_path / "dockerd.log"))
        # the local run of the same study while the image is made; fetching the base image and the wheels
        # mostly waits for the network: the three at once
        with ThreadPoolExecutor(3) as pool, open(tmp_path / "base.log", "w") as base_log, \
                open(tmp_path / "wheelhouse.log", "w") as wheel_log:
            local = pool.submit(_local_run, tmp_path, phases)
            base = pool.submit(dockerengine.base_image, base_log, phases)
            wheels = pool.submit(dockerengine.wheelhouse, ROOT, wheel_log, phases)
            base, wheels = base.result(), wheels.result()
            project = f"lvuqtest{os.getpid()}"
            compose = ["docker-compose", "-f", str(ROOT / "docker" / "compose.yml"), "-p", project]
            env = dict(os.environ, LVUQ_BASE_IMAGE=base, LVUQ_DASHBOARD_PORT=str(_free_port()),
                       LVUQ_STUDY=QUICK_STUDY.relative_to(ROOT).as_posix())
            with phases.phase("image build"), dockerengine.in_build_context(wheels, ROOT) as context_wheels:
                dockerengine.run_logged(compose + ["build"], log, phases.origin, timeout=1800,
                                        env=dict(env, LVUQ_WHEELHOUSE=context_wheels))
            try:
                with phases.phase("compose up"):
                    dockerengine.run_logged(compose + ["up", "--no-build", "--exit-code-from", "driver", "-t", "5"],
                                            log, phases.origin, timeout=1800, env=env)
                with phases.phase("copy out"):
                    driver = subprocess.run(compose + ["ps", "-q", "driver"], env=env, capture_output=True,
                                            text=True, check=True).stdout.strip()
                    for src, dst in (("/data/store.zarr", "docker.zarr"), ("/data/report", "docker-report")):
                        subprocess.run(["docker", "cp", f"{driver}:{src}", str(tmp_path / dst)], check=True,
                                       capture_output=True, timeout=600)
                versions = dockerengine.docker_versions()
            finally:
                with phases.phase("compose down"):
                    dockerengine.run_logged(compose + ["down", "-v", "-t", "5"], log, phases.origin, timeout=600,
                                            env=env)
            assert local.result() == 0, (tmp_path / "local.log").read_text()[-3000:]
        with phases.phase("engine stop"):
            stack.close()
    except subprocess.CalledProcessError as exc:
        raise AssertionError(f"{exc}: {(tmp_path / 'docker.log').read_text()[-6000:]}") from None
    except dockerengine.EngineUnavailable as exc:
        pytest.skip(str(exc))
    finally:
        stack.close()
        log.close()
    with phases.phase("comparison"):
        _compare(tmp_path / "docker.zarr", tmp_path / "docker-report", tmp_path / "local.zarr",
                 tmp_path / "local-report")
    total = round(time.time() - phases.origin, 1)
    print(json.dumps({"versions": versions, "phases": phases.as_dict(), "total": total}))


def _compare(store: Path, report: Path, store_here: Path, report_here: Path) -> None:
    """The store and the analysis of the compose run equal those of the local run."""
    import json

    import numpy as np

    from helpers import SOLVE_RTOL, store_rows

    name = tomllib.loads(QUICK_STUDY.read_text())["study"]["name"]
    in_docker, here = store_rows(store, name), store_rows(store_here, name)
    assert in_docker["x"].shape == (32, 9) and np.all(in_docker["status"] == 2)
    for key in ("x", "role", "role_index", "status"):
        np.testing.assert_array_equal(in_docker[key], here[key], err_msg=key)
    # each worker starts a solve from its previous solution (warm starts), so the QoIs of two runs agree to
    # SOLVE_RTOL (helpers), not bit for bit: 1.1e-10 measured between two stores of the demo
    np.testing.assert_allclose(in_docker["y"], here["y"], rtol=SOLVE_RTOL, atol=0)
    a = json.loads((report / "analysis.json").read_text())
    b = json.loads((report_here / "analysis.json").read_text())
    assert a.keys() == b.keys()
    for qoi in a:
        if not qoi.startswith("_"):
            assert a[qoi]["order"] == b[qoi]["order"]
            np.testing.assert_allclose(a[qoi]["mean"], b[qoi]["mean"], rtol=1e-8)
            np.testing.assert_allclose(a[qoi]["std"], b[qoi]["std"], rtol=1e-8)
            for kind in ("sobol_main", "sobol_total"):
                assert a[qoi][kind].keys() == b[qoi][kind].keys()
                np.testing.assert_allclose(list(a[qoi][kind].values()), list(b[qoi][kind].values()), atol=1e-8)

def _local_run(tmp_path: Path, phases) -> int:
    """QUICK_STUDY run here (a local cluster of 2 workers): the reference; its exit code."""
    import subprocess
    import sys

    from helpers import cli_env

    with phases.phase("local run"), open(tmp_path / "local.log", "w") as err:
        return subprocess.run([sys.executable, "-m", "lvuq.cli", "run", str(QUICK_STUDY), "--store",
                               str(tmp_path / "local.zarr"), "--out", str(tmp_path / "local-report")],
                              env=cli_env(), cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=err,
                              timeout=1800).returncode

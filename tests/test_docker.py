"""docker/: what can be checked without a Docker engine."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import yaml

from lvuq.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker" / "compose.yml").read_text())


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
    # the driver's command is a valid lvuq invocation against that scheduler, on a shipped study
    driver = services["driver"]["command"]
    assert driver[0] == "lvuq"
    args = build_parser().parse_args(driver[1:])
    assert args.command == "run" and args.scheduler == "tcp://scheduler:8786"
    assert args.store.startswith("/data/")
    assert (ROOT / args.study).is_file()


def test_image_installs_with_the_readme_command():
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    readme = (ROOT / "README.md").read_text()
    main_cmd = re.search(r"^    (python -m pip install -e \. && lvuq run workflows/demo.toml)$", readme, re.M)
    assert main_cmd, "README main command not found"
    install = main_cmd.group(1).split(" && ")[0]
    runs = [line[4:].strip() for line in dockerfile.splitlines() if line.startswith("RUN ")]
    assert install in runs
    assert re.search(r"^FROM python:3\.11", dockerfile, re.M)
    copied = {shlex.split(line)[1] for line in dockerfile.splitlines() if line.startswith("COPY ")}
    for needed in ("lvuq", "meshes", "workflows", "pyproject.toml"):
        assert needed in copied
        assert (ROOT / needed).exists()
    assert "OMP_NUM_THREADS=1" in dockerfile

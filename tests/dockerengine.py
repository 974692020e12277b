"""A Docker engine and lvuq's image for the tests, built where no image registry is reachable.

- :func:`engine`: the running Docker engine, or a ``dockerd`` started for the
  test (its log in a file) and stopped afterwards;
  :class:`EngineUnavailable` says why there is none.
- :func:`base_image`: ``lvuq-base:bookworm-KEY`` made from Debian packages
  (``debootstrap --variant=minbase bookworm`` with Python 3.11, from the Debian
  mirror apt uses, then ``docker import``); the root file system is cached as
  a tarball, so that later runs only import it.
- :func:`wheelhouse`: the wheels of lvuq's dependencies (``pip download`` on
  the host, cached per ``pyproject.toml``) for the Dockerfile's ``WHEELHOUSE``
  build argument.
- :func:`run_logged`: a command whose output lines are logged with the
  seconds since the start (where a build or a run spends its time; the
  phases themselves on a :class:`lvuq.workflow.phases.Phases`).

The cache folder is ``$XDG_CACHE_HOME/lvuq/docker`` (default ``~/.cache/lvuq/docker``);
a machine without it builds everything from the package archives.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

from lvuq.workflow.phases import Phases

__all__ = ["BASE_REPOSITORY", "CACHE", "EngineUnavailable", "base_image", "debian_mirror", "docker_versions",
           "engine", "run_logged", "unavailable", "wheelhouse"]

CACHE = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lvuq" / "docker"
#: The base image is tagged ``SUITE-KEY``, KEY a hash of what makes it (a changed package list: a new image).
BASE_REPOSITORY = "lvuq-base"
#: Debian packages of the base image: Python 3.11 with venv (ensurepip), and `python` for python3.
BASE_PACKAGES = ("python3", "python3-venv", "python-is-python3")
SUITE = "bookworm"
#: The Python of the image (Debian bookworm's python3, and the default base image python:3.11-slim).
PYTHON = "3.11"


class EngineUnavailable(RuntimeError):
    """No Docker engine here (the reason is the message)."""


def unavailable() -> str:
    """Why the image cannot be built and run here ("" when it can be tried)."""
    missing = [b for b in ("docker", "docker-compose") if shutil.which(b) is None]
    if missing:
        return f"not installed: {', '.join(missing)} (apt-get install docker.io docker-compose debootstrap)"
    return ""


def run_logged(cmd: list[str], log, origin: float, timeout: float, **kwargs) -> None:
    """Run ``cmd`` to success, each line of its output written to ``log`` after the seconds since ``origin``
    (unix time; Python programs such as docker-compose and pip unbuffered, so that the times are theirs)."""
    env = dict(kwargs.pop("env", os.environ), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace",
                            env=env, **kwargs)
    expired = threading.Event()

    def kill():
        expired.set()
        proc.kill()

    timer = threading.Timer(timeout, kill)
    timer.start()
    try:
        for line in proc.stdout:
            log.write(f"{time.time() - origin:7.1f}  {line}")
        code = proc.wait()
    finally:
        timer.cancel()
        log.flush()
    if expired.is_set():
        raise subprocess.TimeoutExpired(cmd, timeout)
    if code != 0:
        raise subprocess.CalledProcessError(code, cmd)


def _docker(*args: str, timeout: float = 600, check: bool = True, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout, check=check, **kwargs)


def _engine_answers() -> bool:
    try:
        return _docker("info", "--format", "{{.ServerVersion}}", timeout=30, check=False).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@contextlib.contextmanager
def engine(log: Path, timeout: float = 90):
    """The Docker engine: the one running, or a ``dockerd`` started now (stopped on exit)."""
    if _engine_answers():
        yield None
        return
    if shutil.which("dockerd") is None:
        raise EngineUnavailable("no Docker engine runs and dockerd is not installed (apt-get install docker.io)")
    if os.geteuid() != 0:
        raise EngineUnavailable("no Docker engine runs, and starting dockerd needs root")
    with open(log, "wb") as out:
        proc = subprocess.Popen(["dockerd"], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while not _engine_answers():
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = " | ".join(Path(log).read_text(errors="replace").splitlines()[-3:])
                raise EngineUnavailable(f"dockerd did not start (exit code {proc.poll()}): {tail}")
            time.sleep(0.5)
        yield proc
    finally:
        # SIGTERM: dockerd stops its containers and its containerd and removes its pid file and socket, so that
        # the next test (or .ci/run) starts it again; one that hangs goes with its whole session (containerd too)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)


def docker_versions() -> dict[str, str]:
    """Versions of the engine and of docker-compose, e.g. ``{"engine": "20.10.24", "compose": "1.29.2"}``."""
    server = _docker("version", "--format", "{{.Server.Version}}", check=False).stdout.strip()
    compose = subprocess.run(["docker-compose", "version", "--short"], capture_output=True, text=True,
                             timeout=60).stdout.strip()
    return {"engine": server, "compose": compose}


# ------------------------------------------------------------------------ the base image
def debian_mirror(sources: Path = Path("/etc/apt")) -> str | None:
    """The Debian archive apt uses for ``bookworm`` (deb822 ``.sources`` or one-line ``.list`` files)."""
    files = sorted(sources.glob("sources.list.d/*.sources")) + [sources / "sources.list"] \
        + sorted(sources.glob("sources.list.d/*.list"))
    for path in files:
        try:
            text = path.read_text()
        except OSError:
            continue
        if path.suffix == ".sources":
            for stanza in re.split(r"\n\s*\n", text):
                fields = dict(re.findall(r"^(\w[\w-]*):\s*(.*)$", stanza, re.M))
                if SUITE in fields.get("Suites", "").split() and "main" in fields.get("Components", "").split() \
                        and "deb" in fields.get("Types", "").split() and fields.get("Enabled", "yes") != "no":
                    return fields["URIs"].split()[0]
        else:
            for line in text.splitlines():
                m = re.match(r"^deb\s+(?:\[[^\]]*\]\s+)?(\S+)\s+(\S+)\s+(.*)$", line.strip())
                if m and m.group(2) == SUITE and "main" in m.group(3).split():
                    return m.group(1)
    return None


def base_image(log, phases: Phases, cache: Path = CACHE) -> str:
    """The base image in the engine (its name): imported from the cached root file system, made first if need
    be (phases ``debootstrap`` and ``import``)."""
    key = hashlib.sha256(" ".join((SUITE, "minbase") + BASE_PACKAGES).encode()).hexdigest()[:12]
    name = f"{BASE_REPOSITORY}:{SUITE}-{key}"
    if _docker("image", "inspect", name, check=False).returncode == 0:
        return name
    tarball = cache / f"lvuq-base-{SUITE}-{key}.tar"
    if not tarball.exists():
        if shutil.which("debootstrap") is None:
            raise EngineUnavailable("no base image and no debootstrap to make one (apt-get install debootstrap)")
        mirror = debian_mirror()
        if mirror is None:
            raise EngineUnavailable(f"no Debian {SUITE} archive in apt's sources to debootstrap the base image from")
        cache.mkdir(parents=True, exist_ok=True)
        with phases.phase("debootstrap"), tempfile.TemporaryDirectory(dir=cache) as tmp:
            root = Path(tmp) / "root"
            run_logged(["debootstrap", "--variant=minbase", f"--include={','.join(BASE_PACKAGES)}", SUITE,
                        str(root), mirror], log, phases.origin, timeout=1800)
            part = Path(tmp) / "root.tar"
            subprocess.run(["tar", "-C", str(root), "-cf", str(part), "."], check=True, timeout=600)
            part.replace(tarball)
    with phases.phase("import"), open(tarball, "rb") as f:
        subprocess.run(["docker", "import", "-", name], stdin=f, check=True, timeout=600, capture_output=True)
    return name


# ------------------------------------------------------------------------ the wheelhouse
def _requirements(root: Path) -> list[str]:
    doc = tomllib.loads((root / "pyproject.toml").read_text())
    return list(doc["build-system"]["requires"]) + list(doc["project"]["dependencies"])


def wheelhouse(root: Path, log, phases: Phases, cache: Path = CACHE) -> Path:
    """A folder with the wheels of lvuq's build and run dependencies (``pip download`` once per requirement set;
    phase ``pip download``)."""
    reqs = _requirements(root)
    key = hashlib.sha256("\n".join([PYTHON] + reqs).encode()).hexdigest()[:12]
    folder = cache / f"wheelhouse-{key}"
    if folder.is_dir():
        return folder
    cache.mkdir(parents=True, exist_ok=True)
    part = Path(tempfile.mkdtemp(dir=cache, prefix="wheelhouse-part-"))
    try:
        with phases.phase("pip download"):
            run_logged([sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--python-version", PYTHON,
                        "--dest", str(part), *reqs], log, phases.origin, timeout=1800)
        part.replace(folder)
    finally:
        shutil.rmtree(part, ignore_errors=True)
    return folder


@contextlib.contextmanager
def in_build_context(wheels: Path, root: Path, name: str = ".docker-wheelhouse"):
    """``wheels`` linked (or copied) into the build context ``root`` as ``name`` while the image builds."""
    dest = root / name
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir()
    try:
        for f in wheels.iterdir():
            try:
                os.link(f, dest / f.name)
            except OSError:  # another file system
                shutil.copy2(f, dest / f.name)
        yield name
    finally:
        shutil.rmtree(dest, ignore_errors=True)

"""What every ``lvuq`` subcommand shares: the default store, the exit codes, the choices of enumerated
options, progress lines on stderr, JSON on stdout, the store and study of a command, ``--take-over``."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from lvuq.errors import InputError

#: The store of every command without ``--store`` when ``LVUQ_STORE`` is not set (in the current folder).
DEFAULT_STORE = "lvuq-store.zarr"


#: Exit code -> meaning (``lvuq --help`` lists them).
EXIT_CODES = {
    0: "success",
    1: "not done: samples lost with their workers, a --dry-run trial sample that failed, a refused confirmation, "
       "a calibration that spent its [sampler] steps before its effective sample size, an unexpected error",
    2: "bad input: a file, key, value or option (one line on stderr names it; nothing is written)",
    130: "interrupted (Ctrl-C); the same command resumes",
}


#: Choices of enumerated options; tests/test_cli.py checks them against their homes in the library.
RESOLUTIONS = ("coarse", "medium", "fine")          # lvuq.lv.geometry.RESOLUTIONS


ROLES = ("collocation", "validation", "qmc")        # lvuq.sweep.samples.ROLES


STATUSES = ("pending", "running", "ok", "failed")   # lvuq.sweep.store.STATUS


CLUSTERS = ("local", "slurm")                       # lvuq.sweep.clusters


INIT_KINDS = ("model-a", "model-b", "ishigami", "python", "command")  # lvuq.workflow.templates.TEMPLATES


def say(args, line: str) -> None:
    """A progress line on stderr, unless -q."""
    if not getattr(args, "quiet", 0):
        print(line, file=sys.stderr, flush=True)


def store_of(args, announce: bool = True) -> Path:
    """The store of a command: ``--store``, else ``$LVUQ_STORE``, else ``./lvuq-store.zarr``.

    A default store is named on stderr (``announce``; ``lvuq run`` names it in its own summary line).
    """
    if args.store:
        return Path(args.store)
    env = os.environ.get("LVUQ_STORE")
    path = Path(env or DEFAULT_STORE)
    if announce:
        say(args, f"lvuq: store {path}" + (" (LVUQ_STORE)" if env else ""))
    return path


def study_of(args, store: Path) -> str:
    """``--study``, or the one study of the store."""
    if args.study:
        return args.study
    from lvuq.sweep import store as st

    studies = st.list_studies(store)
    if len(studies) != 1:
        raise InputError(f"lvuq {args.command}: --study is required: {store} holds "
                         f"{len(studies)} studies ({', '.join(studies) or 'none'})")
    return studies[0]


def print_json(obj, indent: int = 2) -> None:
    json.dump(obj, sys.stdout, indent=indent, allow_nan=True)
    sys.stdout.write("\n")


def quiet_distributed(args) -> None:
    """distributed's logging at WARNING (it is chatty at INFO: driver and workers) unless ``-v`` was given."""
    _quiet_unless(bool(getattr(args, "verbose", 0)))


def quiet_distributed_for(argv) -> None:
    """:func:`quiet_distributed` for a command line not parsed yet (a driver forked by the kept cluster)."""
    _quiet_unless(any(a == "--verbose" or (a.startswith("-v") and set(a[1:]) == {"v"}) for a in argv))


def _quiet_unless(verbose: bool) -> None:
    if not verbose:
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")


def run_progress(args):
    """The progress callback of ``lvuq run``: ``[lvuq run] ...`` lines on stderr, none with -q."""
    def progress(line: str) -> None:
        say(args, f"[lvuq run] {line}")

    return progress


#: The options that name where a command's tasks run (any of them given: no kept cluster is used).
CLUSTER_OPTIONS = ("workers", "threads_per_worker", "scheduler", "scheduler_file", "cluster", "cluster_config",
                   "dashboard_address")


def named_cluster_options(args) -> dict:
    """The options of :data:`CLUSTER_OPTIONS` the command gave."""
    return {k: getattr(args, k) for k in CLUSTER_OPTIONS if getattr(args, k, None) is not None}


def cluster_options(args, progress=None) -> dict:
    """The cluster options of ``lvuq run`` / ``lvuq calibrate``: those given, with the defaults; when none is
    given and a kept local cluster runs (``lvuq cluster start``), that cluster (named through ``progress``)."""
    given = named_cluster_options(args)
    if not given and not getattr(args, "dry_run", False):
        from lvuq.workflow.keptcluster import running

        kept = running()
        if kept is not None:
            if progress is not None:
                progress(f"on the kept local cluster: {kept.workers} workers at {kept.address} "
                         "(lvuq cluster stop ends it; --cluster local starts a new one)")
            return dict(scheduler_file=kept.scheduler_file, cluster_config=kept.cluster_config, workers=2,
                        threads_per_worker=1, scheduler=None, cluster="local", dashboard_address=None)
    return dict(workers=2, threads_per_worker=1, scheduler=None, scheduler_file=None, cluster="local",
                cluster_config=None, dashboard_address=None) | given


def take_over(args):
    """``--take-over``: False, True (``--yes``) or a function that asks on stderr and reads the answer on stdin."""
    if not getattr(args, "take_over", False):
        return False
    if args.yes:
        return True

    def ask(line: str) -> bool:
        print(f"lvuq: {line}", file=sys.stderr)
        print("lvuq: take its lease over? Only if that driver is gone (its writes would clash) [y/N] ",
              end="", file=sys.stderr, flush=True)
        try:
            answer = sys.stdin.readline() if sys.stdin is not None else ""
        except (OSError, ValueError):  # no stdin: refuse
            answer = ""
        if not answer:
            print("(no answer on stdin)", file=sys.stderr)
        return answer.strip().lower() in ("y", "yes")

    return ask

"""The ``lvuq`` command line: argument parsing (:mod:`lvuq.cli.parser`) and one handler per
subcommand (:mod:`lvuq.cli.studies`, :mod:`lvuq.cli.stores`, :mod:`lvuq.cli.tools`).

Data (JSON, CSV, Markdown) goes to stdout, progress and logs to stderr; the
exit codes are those of :data:`EXIT_CODES`. This package is the only part of lvuq that
prints, configures logging or sets environment variables; the handlers call
the library (:mod:`lvuq.workflow` for studies, :mod:`lvuq.sweep` for the
store, :mod:`lvuq.problemfile`, :mod:`lvuq.lv`, :mod:`lvuq.fibers`).
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Sequence

from lvuq.cli.common import CLUSTERS, DEFAULT_STORE, EXIT_CODES, INIT_KINDS, RESOLUTIONS, ROLES, STATUSES
from lvuq.cli.parser import build_parser
from lvuq.errors import InputError, LvuqError

__all__ = ["CLUSTERS", "DEFAULT_STORE", "EXIT_CODES", "INIT_KINDS", "RESOLUTIONS", "ROLES", "STATUSES",
           "build_parser", "main", "run"]

log = logging.getLogger("lvuq")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 2 bad input, 1 other errors)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage
        return int(exc.code or 0)
    level = logging.ERROR if args.quiet else logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"lvuq: error: {exc}", file=sys.stderr)
        return 2
    except LvuqError as exc:
        print(f"lvuq: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("lvuq: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `lvuq query ... | head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # the file system said no: full, read-only, a folder deleted under the run
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lvuq: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


def run() -> None:
    """Console-script entry point; the process ends without Python's module teardown (0.3 s of CPU with
    dask, zarr and scipy loaded), its output flushed (:func:`lvuq.sweep.workerstart.exit_at_once`)."""
    from lvuq.cli.forkserver import delegate
    from lvuq.sweep.workerstart import exit_at_once

    code = delegate(sys.argv[1:])  # ``lvuq run`` on a kept cluster: a driver forked there, already imported
    exit_at_once(main() if code is None else code)

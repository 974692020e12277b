"""Handlers of the subcommands that read or change a store: ``lvuq status``, ``compact``, ``query``,
``analyze``, ``report``, ``store delete``."""

from __future__ import annotations

import sys

from lvuq.cli.common import print_json, say, store_of, study_of, take_over
from lvuq.errors import InputError

def cmd_status(args) -> int:
    from lvuq.sweep import store as st
    from lvuq.sweep.query import status_counts
    from lvuq.sweep.samples import ROLES

    store = store_of(args)
    studies = [args.study] if args.study else st.list_studies(store)
    out = {s: status_counts(store, s) for s in studies}
    if args.format == "json":
        print_json(out)
        return 0
    if not studies:
        print(f"{store}: no studies")
    w = max(len(r) for r in ROLES + ("total",))
    for s, c in out.items():
        print(f"study {s} ({c['model']}): {c['n_samples']} samples")
        print("  " + "role".ljust(w) + "".join(f"{x:>9}" for x in st.STATUS))
        for r, row in c["by_role"].items():
            print("  " + r.ljust(w) + "".join(f"{row[x]:>9}" for x in st.STATUS))
        print("  " + "total".ljust(w) + "".join(f"{c['counts'][x]:>9}" for x in st.STATUS))
        print(f"  layout {c['layout']}, {len(c['runs'])} runs")
        print("  " + _lease_line(c.get("lease")))
        for run in c["runs"]:
            print("  " + _run_line(run))
    return 0


def _lease_line(lease: dict | None) -> str:
    from lvuq.sweep.lease import describe

    if lease is None:
        return "lease: never taken"
    who = describe(lease) if lease.get("pid") is not None else "an unreadable record"
    if lease["state"] == "held":
        return f"lease: held by {who}, {lease.get('command', '')!r}"
    if lease["state"] == "stale":
        return f"lease: stale ({lease['why']}), last held by {who}; the next driver takes it over"
    return f"lease: free, last held by pid {lease.get('pid')} on host {lease.get('host')} ({lease['why']})"


def _run_line(run: dict) -> str:
    import time as _time

    def t(x):
        return _time.strftime("%Y-%m-%d %H:%M:%S", _time.localtime(x)) if x else "not ended (killed?)"

    return (f"run {run['index']} {run['id']}: {t(run['started'])} -> {t(run.get('ended'))}, host {run['host']}, "
            f"lvuq {run['lvuq_version']}, {run.get('cluster', {}).get('kind', '?')}, batch {run.get('batch')}, "
            f"{run['submitted']} submitted, {run['recorded']} recorded now")


def cmd_compact(args) -> int:
    """``lvuq compact``: merge the per-sample chunks of finished studies into shards; JSON on stdout."""
    from lvuq.errors import StudyBusyError
    from lvuq.sweep import store as st
    from lvuq.sweep.compact import compact_study
    from lvuq.sweep.lease import study_lease

    store = store_of(args)
    studies = [args.study] if args.study else st.list_studies(store)
    out, busy = {}, []
    for s in studies:  # each under its lease; a study another driver holds is left alone
        try:
            with study_lease(store, s, take_over=take_over(args)):
                out[s] = compact_study(store, s, force=args.force)
        except StudyBusyError as exc:
            if len(studies) == 1:
                raise
            print(f"lvuq: {exc}; not compacted", file=sys.stderr)
            busy.append(s)
    print_json(out)
    if busy:
        raise StudyBusyError(f"{len(busy)} studies not compacted, their drivers are running: {', '.join(busy)}")
    return 0


def cmd_query(args) -> int:
    """``lvuq query``: CSV or JSON records on stdout (full float precision, NaN -> null)."""
    from lvuq.jsonsafe import to_json
    from lvuq.sweep.query import records, write_csv

    store = store_of(args)
    if args.calibration:
        from lvuq.workflow.calibrate import calibration_records

        df = calibration_records(store, args.calibration)
    else:
        df = records(store, study_of(args, store), role=args.role, status=args.status)
    if args.format == "json":
        print_json(to_json(df.to_dict(orient="records")), indent=1)
    else:
        write_csv(df, sys.stdout)
    return 0


def cmd_analyze(args) -> int:
    """``lvuq analyze``: JSON (without the density grids) or Markdown on stdout."""
    from lvuq.workflow.analysis import analyze_study
    from lvuq.workflow.report import format_emulators, format_moments, format_selection, format_tables

    store = store_of(args)
    analysis = analyze_study(store, study_of(args, store), sparse=args.sparse)
    if args.format == "markdown":
        parts = [format_tables(analysis), format_moments(analysis), format_selection(analysis),
                 format_emulators(analysis)]
        sys.stdout.write("\n\n".join(p for p in parts if p) + "\n")
        return 0
    print_json({k: ({kk: vv for kk, vv in v.items() if kk != "density"} if k != "study_of" and isinstance(v, dict)
                     and "density" in v else v) for k, v in analysis.items()})
    return 0


def cmd_report(args) -> int:
    """``lvuq report``: writes the report and prints its path."""
    from lvuq.workflow.report import write_report

    store = store_of(args)
    print(write_report(store, study_of(args, store), args.out))
    return 0


def cmd_store(args) -> int:
    """``lvuq store delete``: remove one study from the store, after asking."""
    from lvuq.sweep import store as st
    from lvuq.sweep.delete import delete_study, live_driver

    if args.store_command != "delete":
        raise InputError("lvuq store: give a subcommand: delete")
    store = store_of(args)
    n = int(st.open_study(store, args.study).attrs.get("n_samples", 0))  # an unknown study: the known ones
    holder = live_driver(store, args.study)
    if holder:
        raise InputError(f"lvuq store delete: study {args.study!r} is being run by {holder}; stop that run first")
    if not args.yes:
        print(f"delete study {args.study!r} ({n} samples) from {store}? [y/N] ", end="", file=sys.stderr, flush=True)
        answer = sys.stdin.readline().strip().lower()
        if answer not in ("y", "yes"):
            say(args, "lvuq: nothing deleted")
            return 1
    print_json(delete_study(store, args.study))
    return 0

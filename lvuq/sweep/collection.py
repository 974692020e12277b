"""A collection of studies run as one: ``lvuq run FOLDER/`` (e.g. the paper workflow).

Every ``*.toml`` study file of the folder (sorted by name) is validated
first - a bad file stops everything before anything is written - and then
run (or resumed) one after the other into one store, on one cluster: the
cluster is started once and shared. After the last study the combined report
(:func:`lvuq.uq.paper.write_paper_report`) is written. Like a single study,
the collection resumes: rerunning the command submits only what is not done.
``--dry-run`` lists every study with its sample counts per role (computing
the KL bases of random-field studies, which takes seconds, but solving
nothing).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Callable

from lvuq.errors import StudyFileError
from lvuq.sweep.design import ROLES
from lvuq.sweep.runner import _client, run_study
from lvuq.sweep.studyfile import load_study

__all__ = ["run_collection", "run_collection_cli", "study_files"]

log = logging.getLogger(__name__)


def study_files(folder: str | Path) -> list[Path]:
    """The study files of a collection folder, sorted; refuses an empty folder or duplicate names."""
    folder = Path(folder)
    files = sorted(folder.glob("*.toml"))
    if not files:
        raise StudyFileError(f"{folder}: no study files (*.toml) in this folder")
    names: dict[str, Path] = {}
    for f in files:
        name = load_study(f).name
        if name in names:
            raise StudyFileError(f"{f}: study.name = {name!r} is also the name in {names[name]}; "
                                 "each study of a collection needs its own name")
        names[name] = f
    return files


def run_collection(folder: str | Path, store: str | Path | None = None, *, workers: int = 2,
                   threads_per_worker: int = 1, scheduler: str | None = None, scheduler_file: str | None = None,
                   cluster: str = "local", cluster_config: str | None = None, retry_failed: bool = False,
                   analysis: bool = True, report_dir: str | Path | None = None, dry_run: bool = False,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Run or resume every study of ``folder``; returns ``{"studies": [summaries], "report": path}``.

    The default store is ``lvuq-store.zarr`` in the folder, the default
    report folder ``report-<folder name>`` next to the store; each study's
    own report goes to ``report-<study>`` beside it.
    """
    t0 = time.perf_counter()
    folder = Path(folder).resolve()
    report = progress or log.info
    files = study_files(folder)
    store = Path(store).resolve() if store else folder / "lvuq-store.zarr"
    out: dict = {"folder": str(folder), "store": str(store), "studies": []}
    if dry_run:
        for f in files:
            s = run_study(f, store=store, retry_failed=retry_failed, dry_run=True)
            roles = {r: sum(1 for row in s["rows"] if row["role"] == r) for r in ROLES}
            study = load_study(f)
            rf = study.random_field
            n_kl = sum(1 for k in s["inputs"] if k.startswith("eta_")) if rf else 0
            out["studies"].append({"study": s["study"], "file": str(f), "n_samples": s["n_samples"],
                                   "to_run": len(s["todo"]), "to_run_by_role": roles,
                                   "n_inputs": len(s["inputs"]), "n_kl": n_kl or None,
                                   "orders": list(study.design.orders),
                                   "oversampling": list(study.design.oversampling)})
        out["n_samples"] = sum(s["n_samples"] for s in out["studies"])
        out["to_run"] = sum(s["to_run"] for s in out["studies"])
        return out
    analyses = {}
    with _client(workers, threads_per_worker, scheduler, scheduler_file, cluster, cluster_config) as client:
        for k, f in enumerate(files, 1):
            report(f"[{k}/{len(files)}] {f.name}")
            s = run_study(f, store=store, retry_failed=retry_failed, analysis=analysis, progress=report,
                          client=client, report_dir=store.parent / f"report-{load_study(f).name}")
            out["studies"].append(s)
            if "analysis" in s:
                analyses[s["study"]] = s["analysis"]
    if analysis and len(analyses) == len(files):
        from lvuq.uq.paper import write_paper_report

        dest = Path(report_dir) if report_dir else store.parent / f"report-{folder.name}"
        out["report"] = str(write_paper_report(store, analyses, dest))
    elif analysis:
        report(f"combined report skipped: {len(files) - len(analyses)} studies are not complete")
    out["wall_time"] = time.perf_counter() - t0
    return out


def run_collection_cli(args, err: Callable[[str], None]) -> int:
    """``lvuq run FOLDER``: progress on stderr; the studies (dry run) or the report path on stdout."""
    out = run_collection(args.study, store=args.store, workers=args.workers,
                         threads_per_worker=args.threads_per_worker, scheduler=args.scheduler,
                         scheduler_file=args.scheduler_file, cluster=args.cluster,
                         cluster_config=args.cluster_config, retry_failed=args.retry_failed,
                         analysis=not args.no_analysis, report_dir=args.report_dir, dry_run=args.dry_run,
                         progress=err)
    if args.dry_run:
        for s in out["studies"]:
            err(f"{s['study']}: {s['to_run']} of {s['n_samples']} samples to run {s['to_run_by_role']}")
        err(f"dry run: {out['to_run']} of {out['n_samples']} samples in {len(out['studies'])} studies would run")
        json.dump(out, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    lost = sum(len(s.get("lost", [])) for s in out["studies"])
    for s in out["studies"]:
        c = s["counts"]
        err(f"{s['study']}: {c['ok']} ok, {c['failed']} failed, {c['pending'] + c['running']} not done")
    if "report" in out:
        from lvuq.uq.report import format_tables

        for s in out["studies"]:
            if "analysis" in s:
                print(f"## {s['study']}\n\n{format_tables(s['analysis'])}\n")
        print(f"report: {out['report']}")
    return 1 if lost else 0

"""A collection of studies run as one: ``lvuq run FOLDER/`` (e.g. the paper workflow) or ``lvuq run SCAN.toml``.

A collection is either every ``*.toml`` study file of a folder (sorted by
name) or the studies of a scan file (:func:`lvuq.workflow.scan.expand_scan`:
one study per grid point). Every study is validated first - a bad file stops
everything before anything is written - then each model is built once
(preflight), and the studies run (or resume) one after the other into one
store, on one cluster: the cluster is started once and shared. After the last
study the combined report is written: :func:`lvuq.workflow.paper.write_paper_report`
for a folder, :func:`lvuq.workflow.scanreport.write_scan_report` (indices and
statistics against the scanned values) for a scan. Like a single study, the
collection resumes: rerunning the command submits only what is not done.
``--dry-run`` lists every study with its sample counts per role (computing
the KL bases of random-field studies, which takes seconds, but solving
nothing).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable

from lvuq.errors import StudyFileError
from lvuq.sweep.models import preflight, task_spec
from lvuq.sweep.runner import cluster_client
from lvuq.sweep.samples import ROLES
from lvuq.workflow.paper import write_paper_report
from lvuq.workflow.run import preload_report_on_workers, run_study
from lvuq.workflow.scan import Scan, expand_scan
from lvuq.workflow.study import Study
from lvuq.workflow.studyfile import load_study

__all__ = ["check_studies", "collection_studies", "corrections_last", "run_collection", "study_files"]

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


def collection_studies(source: str | Path) -> tuple[list[Study], Scan | None]:
    """The validated studies of a collection folder or of a scan file (and the scan, or None)."""
    source = Path(source)
    if source.is_dir():
        return corrections_last([load_study(f) for f in study_files(source)]), None
    scan = expand_scan(source)
    return scan.studies, scan


def corrections_last(studies: list[Study]) -> list[Study]:
    """The studies in their order, the correction studies ([correction] low_fidelity) after all others.

    A correction needs the surrogates of the cheaper study it corrects, so it
    runs after it when that one is in the collection too; running every
    correction last also keeps its (usually heavier: P2) forward maps out of
    the workers' memory while the other studies run.
    """
    done = [s for s in studies if not s.correction]
    waiting = [s for s in studies if s.correction]
    names = {s.name for s in waiting}
    while waiting:
        ready = [s for s in waiting if s.correction["low_fidelity"] not in names
                 or any(d.name == s.correction["low_fidelity"] for d in done)]
        if not ready:  # a cycle (a corrects b corrects a): in file order, the analysis then says what is missing
            return done + waiting
        done.append(ready[0])
        waiting.remove(ready[0])
    return done


def check_studies(studies: list[Study | Path]) -> None:
    """Build the model of every study once (one build per distinct model), before anything runs."""
    seen = set()
    for study in studies:
        study = study if isinstance(study, Study) else load_study(study)
        key = (study.model, repr(sorted((k, repr(v)) for k, v in study.options.items())))
        if key not in seen:
            seen.add(key)
            preflight(task_spec(study, "", 0))


def run_collection(source: str | Path, store: str | Path | None = None, *, workers: int = 2,
                   threads_per_worker: int = 1, scheduler: str | None = None, scheduler_file: str | None = None,
                   cluster: str = "local", cluster_config: str | None = None, retry_failed: bool = False,
                   analysis: bool = True, report_dir: str | Path | None = None, dry_run: bool = False,
                   progress: Callable[[str], None] | None = None, dashboard_address: str | None = None,
                   take_over=False) -> dict:
    """Run or resume every study of a folder or a scan file; returns ``{"studies": [summaries], "report": path}``.

    The default store is ``lvuq-store.zarr`` in the folder (next to the scan
    file), the default report folder ``report-<folder name>`` (``report-<scan
    name>``) next to the store; each study's own report goes to
    ``report-<study>`` beside it. Each study holds its own lease while it runs
    (``take_over``: see :func:`lvuq.workflow.run.run_study`).
    """
    t0 = time.perf_counter()
    source = Path(source).resolve()
    report = progress or log.info
    studies, scan = collection_studies(source)
    home = source if scan is None else source.parent
    store = Path(store).resolve() if store else home / "lvuq-store.zarr"
    out: dict = {("folder" if scan is None else "scan"): str(source), "store": str(store), "studies": []}
    if dry_run:
        for study in studies:
            s = run_study(study, store=store, retry_failed=retry_failed, dry_run=True)
            roles = {r: sum(1 for row in s["rows"] if row["role"] == r) for r in ROLES}
            rf = study.random_field
            n_kl = sum(1 for k in s["inputs"] if k.startswith("eta_")) if rf else 0
            out["studies"].append({"study": s["study"], "file": str(study.path), "n_samples": s["n_samples"],
                                   "to_run": len(s["todo"]), "to_run_by_role": roles,
                                   "n_inputs": len(s["inputs"]), "n_kl": n_kl or None,
                                   "orders": list(study.design.orders),
                                   "oversampling": list(study.design.oversampling)})
        out["n_samples"] = sum(s["n_samples"] for s in out["studies"])
        out["to_run"] = sum(s["to_run"] for s in out["studies"])
        return out
    check_studies(studies)
    analyses = {}
    preload_report_on_workers()
    with cluster_client(scheduler=scheduler, scheduler_file=scheduler_file, cluster=cluster, workers=workers,
                        threads_per_worker=threads_per_worker, cluster_config=cluster_config,
                        dashboard_address=dashboard_address) as client:
        for k, study in enumerate(studies, 1):
            report(f"[{k}/{len(studies)}] {study.name}")
            s = run_study(study, store=store, retry_failed=retry_failed, analysis=analysis, progress=report,
                          client=client, report_dir=store.parent / f"report-{study.name}", checked=True,
                          take_over=take_over)
            out["studies"].append(s)
            if "analysis" in s:
                analyses[s["study"]] = s["analysis"]
    if analysis and len(analyses) == len(studies):
        name = source.name if scan is None else scan.name
        dest = Path(report_dir) if report_dir else store.parent / f"report-{name}"
        if scan is None:
            out["report"] = str(write_paper_report(store, analyses, dest))
        else:
            from lvuq.workflow.scanreport import write_scan_report

            out["report"] = str(write_scan_report(store, scan, analyses, dest))
    elif analysis:
        report(f"combined report skipped: {len(studies) - len(analyses)} studies are not complete")
    out["wall_time"] = time.perf_counter() - t0
    return out

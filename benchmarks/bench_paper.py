"""Wall time of the full reproduction (workflows/paper/): measured for one Model B case, estimated for all.

Usage::

    python benchmarks/bench_paper.py [--case model-b-s0.1-l10] [--workers 2] [--store DIR]

1. A dry run of ``workflows/paper/`` gives every study's sample count.
2. One Model B case is run for real (2 local workers, fresh temporary store,
   analysis and report included) and timed: wall time, samples per second.
3. The estimate of the whole reproduction is the total sample count divided
   by the measured rate (all studies use the same mesh and model), plus the
   measured analysis time per study. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="model-b-s0.1-l10")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--store", default=None)
    args = ap.parse_args()

    from lvuq.workflow.collection import run_collection
    from lvuq.workflow.run import run_study

    paper = ROOT / "workflows" / "paper"
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(args.store or tmp) / "bench-paper.zarr"
        plan = run_collection(paper, store=store, dry_run=True)
        t0 = time.perf_counter()
        summary = run_study(paper / f"{args.case}.toml", store=store, workers=args.workers,
                            progress=lambda line: print(line, file=sys.stderr))
        wall = time.perf_counter() - t0
    n = summary["n_samples"]
    sample_time = summary.get("sample_time", wall)
    rate = n / sample_time
    analysis_time = wall - sample_time
    total = plan["n_samples"]
    estimate = total / rate + analysis_time * len(plan["studies"])
    print(json.dumps({
        "measured_case": args.case, "workers": args.workers, "n_samples": n,
        "counts": summary["counts"], "wall_time_s": round(wall, 1), "sample_time_s": round(sample_time, 1),
        "samples_per_s": round(rate, 3), "analysis_and_report_s": round(analysis_time, 1),
        "paper_studies": {s["study"]: s["n_samples"] for s in plan["studies"]},
        "paper_total_samples": total, "paper_estimate_s": round(estimate), "paper_estimate_min": round(estimate / 60, 1),
    }, indent=1))


if __name__ == "__main__":
    main()

"""A short LV study on 1 and on 2 local workers: does it scale? Prints JSON.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scaling.py [--mesh meshes/lv-medium.msh]
        [--samples 20] [--repeat 1]

Each run is a whole `run_study` (no analysis) into a new store: cluster start,
worker warm-up (lvuq.sweep.warmup), the driver's preparation, the samples.
``--running-cluster`` also times the study on a local cluster started
beforehand whose workers already ran one study on the mesh (their forward
maps and solver factors kept, as on a cluster that serves several studies):
only the driver's preparation and the samples are left, so this is the
runner's parallel efficiency. (The earlier study has its means moved by 0.3
standard deviations, so none of its samples is one of the timed ones: the
workers' warm starts come from near, not equal, points.)
Model A (9 inputs) on the paper-size mesh by default; the samples are
collocation points of a design with that many samples. The target is a
speed-up of at least 1.8 with 2 workers on 20 samples.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def study_file(folder: Path, mesh: Path, n: int, name: str = "scale", shift: float = 0.0,
               element: str = "P1") -> Path:
    """Model A with ``n`` collocation samples; ``shift``: every mean moved by that many stds (other samples)."""
    from lvuq.lv.model import MODEL_A

    text = (f'[study]\nname = "{name}"\nmodel = "lv"\n[model]\nmesh = "{mesh}"\nelement = "{element}"\n'
            + "".join(f'[inputs.{k}]\ndistribution = "{d}"\nmean = {m + shift * s:.6g}\nstd = {s}\n'
                      for k, (d, m, s, _) in MODEL_A.items())
            + f"[design]\norders = [1]\noversampling = [{n / 10:.6g}]\nvalidation = 0\nqmc = 0\n")
    p = folder / f"{name}.toml"
    p.write_text(text)
    return p


def one_run(p: Path, workers: int) -> dict:
    from lvuq.workflow.run import run_study

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        out = run_study(p, store=Path(tmp) / "s.zarr", workers=workers, analysis=False, progress=lambda s: None)
        wall = time.perf_counter() - t0
    return {"workers": workers, "wall_s": wall, "sample_time_s": out.get("sample_time"),
            "ok": out["counts"]["ok"], "n": out["n_samples"]}


def on_running_cluster(p: Path, workers: int, other: Path) -> dict:
    from distributed import LocalCluster

    from lvuq.models.workerenv import BLAS_ENV
    from lvuq.workflow.run import run_study

    with tempfile.TemporaryDirectory() as tmp, LocalCluster(
            n_workers=workers, threads_per_worker=1, env=dict(BLAS_ENV), host="127.0.0.1",
            dashboard_address=None) as lc:
        # another study on the same mesh first (means moved by 0.3 std: none of the timed samples)
        run_study(other, store=Path(tmp) / "first.zarr", scheduler=lc.scheduler_address, analysis=False,
                  progress=lambda s: None)
        t0 = time.perf_counter()
        out = run_study(p, store=Path(tmp) / "s.zarr", scheduler=lc.scheduler_address, analysis=False,
                        progress=lambda s: None)
        wall = time.perf_counter() - t0
    return {"workers": workers, "wall_s": wall, "ok": out["counts"]["ok"], "n": out["n_samples"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "lv-medium.msh"))
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--element", default="P1", help="P1 (default) or P2: ~8x the work per sample")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--running-cluster", action="store_true", help="also time it on a running, warmed cluster")
    args = ap.parse_args()
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    with tempfile.TemporaryDirectory() as tmp:
        p = study_file(Path(tmp), Path(args.mesh).resolve(), args.samples, element=args.element)
        runs = [one_run(p, w) for _ in range(args.repeat) for w in (1, 2)]
        other = study_file(Path(tmp), Path(args.mesh).resolve(), args.samples, name="before", shift=0.3,
                           element=args.element)
        running = ([on_running_cluster(p, w, other) for _ in range(args.repeat) for w in (1, 2)]
                   if args.running_cluster else [])
    best = {w: min(r["wall_s"] for r in runs if r["workers"] == w) for w in (1, 2)}
    from machine import machine_info

    out = {"machine": machine_info(), "mesh": args.mesh, "element": args.element, "samples": runs[0]["n"], "load_average": os.getloadavg(), "runs": runs,
           "wall_1_worker_s": best[1], "wall_2_workers_s": best[2], "speedup": best[1] / best[2]}
    if running:
        warm = {w: min(r["wall_s"] for r in running if r["workers"] == w) for w in (1, 2)}
        out.update(running_cluster_runs=running, running_cluster_speedup=warm[1] / warm[2])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

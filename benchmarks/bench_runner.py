"""Benchmark of the study runner; prints JSON.

1. Per-sample overhead of the runner (Dask task + store reads/writes) with 2
   worker processes on ~500 Ishigami samples (the model itself takes ~10 us):
   ``sample_time / n`` on a cluster started beforehand (target < 20 ms), and
   the end-to-end time of ``run_study`` with its own LocalCluster.
2. With ``--lv``: LV study throughput (samples/s) with 1 and 2 workers on
   meshes/lv-medium.msh (target: 2 workers >= 1.8x faster), and the
   warm-start effect (``--lv`` runs a sequence of solves with and without).

    OMP_NUM_THREADS=1 python benchmarks/bench_runner.py [--lv] [--lv-samples 8]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ISHIGAMI = """[study]
name = "bench"
model = "ishigami"
[design]
orders = [6]
oversampling = [2]
validation = 84
qmc = 248
"""  # 2 * 84 + 84 + 248 = 500 samples


def bench_overhead(folder: Path) -> dict:
    from distributed import LocalCluster

    from lvuq.sweep.clusters import BLAS_ENV
    from lvuq.workflow.run import run_study

    study = folder / "ish.toml"
    study.write_text(ISHIGAMI)
    with LocalCluster(n_workers=2, threads_per_worker=1, env=dict(BLAS_ENV), dashboard_address=":0") as lc:
        out = run_study(study, store=folder / "a.zarr", scheduler=lc.scheduler_address, analysis=False)
        again = run_study(study, store=folder / "a.zarr", scheduler=lc.scheduler_address, analysis=False)
    t0 = time.perf_counter()
    e2e = run_study(study, store=folder / "b.zarr", analysis=False)
    e2e_time = time.perf_counter() - t0
    n = out["n_samples"]
    return {"n_samples": n, "workers": 2, "sample_time_s": out["sample_time"],
            "per_sample_overhead_ms": 1e3 * out["sample_time"] / n,
            "target_ms": 20.0, "resume_noop_s": again["wall_time"],
            "end_to_end_with_local_cluster_s": e2e_time, "ok": out["counts"]["ok"]}


def bench_lv(folder: Path, n: int) -> dict:
    from lvuq.workflow.run import run_study

    mesh = ROOT / "meshes" / "lv-medium.msh"
    text = (f'[study]\nname = "lvbench"\nmodel = "lv"\n[model]\nmesh = "{mesh}"\n'
            + "".join(f'[inputs.{k}]\ndistribution = "{d}"\nmean = {m}\nstd = {s}\n' for k, d, m, s in
                      [("C", "lognormal", 1.1, 0.165), ("bff", "normal", 6.6, 0.99)])
            + f"[design]\norders = [1]\noversampling = [1]\nvalidation = 0\nqmc = {n - 3}\n")
    out = {}
    for workers in (1, 2):
        study = folder / f"lv{workers}.toml"
        study.write_text(text)
        res = run_study(study, store=folder / f"lv{workers}.zarr", workers=workers, analysis=False)
        out[f"workers_{workers}"] = {"n_samples": res["n_samples"], "sample_time_s": res["sample_time"],
                                     "samples_per_s": res["n_samples"] / res["sample_time"],
                                     "counts": res["counts"]}
    out["speedup_2_vs_1"] = out["workers_1"]["sample_time_s"] / out["workers_2"]["sample_time_s"]
    out["target_speedup"] = 1.8
    return out


def bench_warm_start(n: int) -> dict:
    import numpy as np

    from lvuq.lv.model import LVForwardMap
    from lvuq.sweep.samples import unit_points
    from lvuq.uq.distributions import to_inputs
    from lvuq.lv.model import MODEL_A

    fm = LVForwardMap(str(ROOT / "meshes" / "lv-medium.msh"))
    specs = [{"name": k, "distribution": v[0], "mean": v[1], "std": v[2]} for k, v in MODEL_A.items()]
    xs = to_inputs(unit_points("halton", 9, 2, 0, n), specs)
    out = {}
    for warm in (False, True):
        guess, its, times, conv = None, [], [], 0
        for x in xs:
            r = fm.solve(dict(zip(MODEL_A, x)), initial_guess=guess if warm else None)
            its.append(r.newton_iterations)
            times.append(r.wall_time)
            conv += bool(r.converged)
            if r.converged:
                guess = r.displacement
        out["warm" if warm else "cold"] = {"newton_iterations_mean": float(np.mean(its)),
                                           "wall_time_mean_s": float(np.mean(times)), "converged": conv}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lv", action="store_true", help="also the LV throughput and warm-start benchmarks")
    ap.add_argument("--lv-samples", type=int, default=8)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        result = {"overhead": bench_overhead(Path(tmp))}
        if args.lv:
            result["lv_throughput"] = bench_lv(Path(tmp), args.lv_samples)
            result["warm_start"] = bench_warm_start(args.lv_samples)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

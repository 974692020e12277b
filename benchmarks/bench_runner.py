"""Benchmark of the study runner; prints JSON.

1. Per-sample overhead of the runner (Dask task + store reads/writes) with 2
   worker processes on 500 Ishigami samples (the model itself takes ~10 us):
   ``sample_time / n`` on a cluster started beforehand, with one sample per
   task (``[design] batch = 1``: how LV studies run; target < 10 ms) and with
   automatic batches, and the time of a resume that has nothing to do.
2. With ``--lv``: LV study throughput (samples/s) with 1 and 2 workers on
   meshes/lv-medium.msh (target: 2 workers >= 1.8x faster), and the
   warm-start effect (``--lv`` runs a sequence of solves with and without).

3. With ``--against OLD_SRC``: one sample per task with this lvuq and with an
   older one (``git archive <commit> lvuq | tar -x -C OLD_SRC``), alternating
   ``--rounds`` times in fresh processes, so that both see the same machine load.

    OMP_NUM_THREADS=1 python benchmarks/bench_runner.py [--lv] [--lv-samples 8] [--against OLD_SRC --rounds 4]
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


def _noop(i):
    return i


def bench_overhead(folder: Path) -> dict:
    """Per-sample runner overhead with one sample per task (as LV studies run) and with automatic batches."""
    from distributed import Client, LocalCluster

    from lvuq.sweep.clusters import BLAS_ENV
    from lvuq.workflow.run import run_study

    out = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, env=dict(BLAS_ENV), dashboard_address=":0") as lc:
        for label, extra in (("one_sample_per_task", "batch = 1\n"), ("automatic_batches", "")):
            study = folder / f"{label}.toml"
            study.write_text(ISHIGAMI + extra)
            res = run_study(study, store=folder / f"{label}.zarr", scheduler=lc.scheduler_address, analysis=False)
            again = run_study(study, store=folder / f"{label}.zarr", scheduler=lc.scheduler_address,
                              analysis=False)
            n = res["n_samples"]
            compaction = res["compaction"]["seconds"]  # at the end of the run, once per study
            out[label] = {"n_samples": n, "batch": res["batch"], "sample_time_s": res["sample_time"],
                          "compaction_s": compaction, "compaction_files": [res["compaction"]["files_before"],
                                                                          res["compaction"]["files_after"]],
                          "per_sample_overhead_ms": 1e3 * (res["sample_time"] - compaction) / n,
                          "resume_noop_s": again["wall_time"], "ok": res["counts"]["ok"]}
        with Client(lc) as c:  # the bare Dask cost of 500 tasks on this machine now (the load varies)
            t0 = time.perf_counter()
            c.gather(c.map(_noop, range(500), pure=False))
            out["bare_dask_task_ms"] = 1e3 * (time.perf_counter() - t0) / 500
    out["target_ms_one_sample_per_task"] = 10.0
    out["store_ms_per_sample_one_per_task"] = (out["one_sample_per_task"]["per_sample_overhead_ms"]
                                               - out["bare_dask_task_ms"])
    out["ratio_one_sample_vs_batched"] = (out["one_sample_per_task"]["per_sample_overhead_ms"]
                                          / out["automatic_batches"]["per_sample_overhead_ms"])
    return out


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


_AGAINST = r'''
import json, sys
from pathlib import Path
from distributed import LocalCluster
from lvuq.workflow.run import run_study
folder = Path(sys.argv[1])
with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0", env={"OMP_NUM_THREADS": "1"}) as lc:
    out = run_study(folder / "s.toml", store=folder / "s.zarr", scheduler=lc.scheduler_address, analysis=False)
import lvuq
print(json.dumps({"sample_time": out["sample_time"], "n": out["n_samples"], "lvuq": lvuq.__file__,
                  "compaction": out.get("compaction", {}).get("seconds", 0.0)}))
'''


_TASK_ONLY = r'''
import json, sys, time
from pathlib import Path
import numpy as np
from lvuq.workflow.studyfile import load_study
from lvuq.workflow.run import prepare
from lvuq.workflow.design import design_rows
import lvuq.sweep.models as m
folder = Path(sys.argv[1])
s = load_study(folder / "s.toml")
prepare(folder / "t.zarr", s)
task = m.task_spec(s, folder / "t.zarr", 500)
x = design_rows(s).x
ts = []
for i in range(80):  # the task function in this process: store reads and writes of one sample, no Dask
    t = time.perf_counter()
    m.run_batch(task, [i], [x[i].tolist()]) if hasattr(m, "run_batch") else m.run_sample(task, i, x[i].tolist())
    ts.append(time.perf_counter() - t)
print(json.dumps({"task_ms": 1e3 * float(np.median(ts[10:]))}))
'''


def bench_against(old_src: Path, rounds: int) -> dict:
    """Per-sample time with one sample per task: this lvuq vs the one in ``old_src`` (fresh processes)."""
    import os
    import statistics
    import subprocess

    res: dict = {"old": [], "new": []}
    for _ in range(rounds):
        for which in ("old", "new"):
            with tempfile.TemporaryDirectory() as tmp:
                Path(tmp, "s.toml").write_text(ISHIGAMI + ("batch = 1\n" if which == "new" else ""))
                # run in the temporary folder: `python -c` puts the working directory first on sys.path,
                # so started from the repository it would import this lvuq in place of the old one
                env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(old_src if which == "old" else ROOT))
                out = subprocess.run([sys.executable, "-c", _AGAINST, tmp], env=env, capture_output=True,
                                     text=True, check=True, cwd=tmp)
                r = json.loads(out.stdout.strip().splitlines()[-1])
                expected = Path(old_src if which == "old" else ROOT).resolve() / "lvuq"
                if Path(r["lvuq"]).resolve().parent != expected:
                    raise RuntimeError(f"the {which} run imported {r['lvuq']}, not {expected}")
                task = subprocess.run([sys.executable, "-c", _TASK_ONLY, tmp], env=env, capture_output=True,
                                      text=True, check=True, cwd=tmp)
                res[which].append({"ms_per_sample": 1e3 * (r["sample_time"] - r["compaction"]) / r["n"],
                                   "ms_per_sample_with_compaction": 1e3 * r["sample_time"] / r["n"],
                                   "task_only_ms": json.loads(task.stdout.strip().splitlines()[-1])["task_ms"]})
    for which in ("old", "new"):
        for k in ("ms_per_sample", "ms_per_sample_with_compaction", "task_only_ms"):
            res[f"{which}_median_{k}"] = statistics.median(r[k] for r in res[which])
    res["ratio_new_vs_old"] = res["new_median_ms_per_sample"] / res["old_median_ms_per_sample"]
    res["ratio_new_vs_old_task_only"] = res["new_median_task_only_ms"] / res["old_median_task_only_ms"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lv", action="store_true", help="also the LV throughput and warm-start benchmarks")
    ap.add_argument("--lv-samples", type=int, default=8)
    ap.add_argument("--against", type=Path, default=None, help="source tree of an older lvuq to compare with")
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args(argv)
    if args.against:
        json.dump({"against": bench_against(args.against, args.rounds)}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        result = {"overhead": bench_overhead(Path(tmp))}
        if args.lv:
            result["lv_throughput"] = bench_lv(Path(tmp), args.lv_samples)
            result["warm_start"] = bench_warm_start(args.lv_samples)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from machine import machine_info

    result["machine"] = machine_info()
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A worker's share of a shape study (Model C), in one process: Newton updates and CPU per sample with the
first-order warm starts along the geometry inputs, against zero geometry columns (the starts of an lvuq
without them); prints JSON.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_shape_warmstarts.py
        [--study workflows/paper/model-c.toml] [--samples 60] [--rounds 1]

The study's design is made in a temporary folder (its own store, a fresh
cache folder: nothing kept from another run). Its samples run in the
runner's near-first order, every second one (one of 2 workers' share), the
first ``--samples`` of those, through the LV kind as a worker runs them,
after the worker's warm-up. ``shape``: the warm-up's derivatives as lvuq
computes them; ``zero``: the columns of the geometry inputs set to zero
after the warm-up, so a start predicts the change of the material and fiber
inputs only. The two alternate ``--rounds`` times, each in a new process;
CPU times of the solving thread. The QoIs of the two agree to the Newton
tolerance (``max_rel_qoi_difference``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def one(mode: str, study_file: Path, samples: int) -> dict:
    import numpy as np

    from bench_kl_warmstarts import share

    from lvuq.models import prepared
    from lvuq.sweep import models
    from lvuq.sweep.runner import near_first
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.design import design_rows
    from lvuq.workflow.run import prepare
    from lvuq.workflow.studyfile import load_study

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["LVUQ_CACHE_DIR"] = str(Path(tmp) / "cache")  # no derivatives kept from another run
        study = load_study(study_file)
        store = Path(tmp) / "s.zarr"
        prepare(store, study)
        x = design_rows(study).x
        task = models.task_spec(study, store, len(x))
        models.clear_caches()
        t0 = time.thread_time()
        warm_up(task)
        warm_cpu = time.thread_time() - t0
        kind, state = prepared(task)
        names = tuple(task["inputs"])
        shape = [j for j, n in enumerate(names) if n in state.geometry.names]
        if mode == "zero":
            z0, u0, S = state.starts.origins[names]
            S = S.copy()
            S[:, shape] = 0.0
            state.starts.set_origin(names, z0, u0, S)
        rows = [models._row(task, int(i), x[i]) for i in near_first(np.arange(len(x)), x)[::2][:samples]]
        out = share(kind, state, task, rows)
    return {"mode": mode, "geometry_inputs": [names[j] for j in shape], "warm_up_cpu_s": round(warm_cpu, 3), **out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default=str(ROOT / "workflows" / "paper" / "model-c.toml"))
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--mode", choices=["shape", "zero"], help=argparse.SUPPRESS)  # one process's run
    args = ap.parse_args()
    study = Path(args.study).resolve()
    if args.mode:
        print(json.dumps(one(args.mode, study, args.samples)))
        return
    import numpy as np

    from machine import machine_info

    runs = []
    for _ in range(args.rounds):
        pair = {}
        for mode in ("shape", "zero"):
            p = subprocess.run([sys.executable, __file__, "--mode", mode, "--study", str(study), "--samples",
                                str(args.samples)], capture_output=True, text=True, check=True)
            pair[mode] = json.loads(p.stdout.strip().splitlines()[-1])
        ys, yz = (np.asarray(pair[m].pop("y")) for m in ("shape", "zero"))
        runs.append({**pair, "max_rel_qoi_difference": float(np.nanmax(np.abs(ys - yz) / np.maximum(np.abs(yz),
                                                                                                     1e-300)))})
    print(json.dumps({"machine": machine_info(), "study": str(study), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()

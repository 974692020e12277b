"""A worker's share of a Model B sweep (a random fiber field), in one process: Newton updates and CPU per
sample with the first-order warm starts along the KL modes, against zero KL columns (the starts of an
lvuq without them); prints JSON.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_kl_warmstarts.py [--mesh meshes/lv-medium.msh]
        [--sigma 0.1 0.5] [--length 3.0] [--oversampling 4] [--rounds 1]

The study is Model B (Model A inputs at their means, the squared-exponential
fiber field of ``--sigma`` rad and ``--length`` cm, its KL coefficients the
inputs), PCE order 1 with ``--oversampling`` times as many collocation points as
terms (n_KL + 1); its store and KL
basis are made in a temporary folder. The samples run in the runner's
near-first order, every second one (one of 2 workers' share), through the
LV kind as a worker runs them, after the worker's warm-up. ``kl``: rows carry
the field's modes (the derivatives along them are computed at the first
sample); ``zero``: rows carry zero modes, so the derivatives of the KL
coefficients are zero columns. The two alternate ``--rounds`` times per
sigma, each in a new process (no kept solutions or derivatives on disk: a
fresh cache folder each); CPU times of the solving thread. The QoIs of the
two agree to the Newton tolerance (``max_rel_qoi_difference``).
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


def study_text(mesh: Path, sigma: float, length: float, n: float) -> str:
    return (f'[study]\nname = "mb"\nmodel = "lv"\n[model]\nmesh = "{mesh}"\nelement = "P1"\npressure = 2.0\n'
            f'base_spring = 1.0\n[random_field]\nsigma = {sigma}\nlength = {length}\n'
            f'[design]\norders = [1]\noversampling = [{n}]\nrule = "halton"\nvalidation = 0\nqmc = 0\n')


def share(kind, state, task: dict, rows) -> dict:
    """Evaluate ``rows`` one after another as a worker does: CPU seconds of the solving thread, Newton updates
    and GMRES iterations per sample (summarised), and the QoIs (``y``)."""
    import numpy as np

    solver = state.forward_map.linear_solver
    cpu, updates, krylov, ys = [], [], [], []
    for row in rows:
        k0 = solver.stats.get("krylov_iterations", 0)
        t0 = time.thread_time()
        (ev,) = kind.evaluate_rows(state, task, [row])
        cpu.append(time.thread_time() - t0)
        updates.append(ev.newton_iterations)
        krylov.append(solver.stats.get("krylov_iterations", 0) - k0)
        ys.append(np.asarray(ev.y, dtype=float))
    return {"samples": len(cpu), "median_cpu_s": round(float(np.median(cpu)), 4),
            "mean_cpu_s": round(float(np.mean(cpu)), 4), "newton_per_sample": round(float(np.mean(updates)), 2),
            "gmres_per_sample": round(float(np.mean(krylov)), 2), "y": np.asarray(ys).tolist()}


def one(mode: str, mesh: Path, sigma: float, length: float, n: float) -> dict:
    import dataclasses

    import numpy as np

    from lvuq.models import prepared
    from lvuq.sweep import models
    from lvuq.sweep.runner import near_first
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.design import design_rows
    from lvuq.workflow.run import _with_kl, prepare
    from lvuq.workflow.studyfile import load_study

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["LVUQ_CACHE_DIR"] = str(Path(tmp) / "cache")  # no derivatives kept from another run
        f = Path(tmp) / "mb.toml"
        f.write_text(study_text(mesh, sigma, length, n))
        store = Path(tmp) / "s.zarr"
        study, basis = _with_kl(load_study(f), store)
        prepare(store, study, kl=basis)
        x = design_rows(study).x
        task = models.task_spec(study, store, len(x))
        models.clear_caches()
        warm_up(task)
        kind, state = prepared(task)
        rows = []
        for i in near_first(np.arange(len(x)), x)[::2]:
            row = models._row(task, int(i), x[i])
            if mode == "zero":
                row = dataclasses.replace(row, fiber_modes=np.zeros_like(row.fiber_modes))
            rows.append(row)
        out = share(kind, state, task, rows)
    return {"mode": mode, "sigma": sigma, "length": length, "n_kl": sum(n.startswith("eta_") for n in task["inputs"]),
            **out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "lv-medium.msh"))
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.1, 0.5])
    ap.add_argument("--length", type=float, default=3.0)
    ap.add_argument("--oversampling", type=float, default=4.0)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--mode", choices=["kl", "zero"], help=argparse.SUPPRESS)  # one process's run
    args = ap.parse_args()
    mesh = Path(args.mesh).resolve()
    if args.mode:
        print(json.dumps(one(args.mode, mesh, args.sigma[0], args.length, args.oversampling)))
        return
    import numpy as np

    from machine import machine_info

    runs = []
    for sigma in args.sigma:
        for _ in range(args.rounds):
            pair = {}
            for mode in ("kl", "zero"):
                p = subprocess.run([sys.executable, __file__, "--mode", mode, "--mesh", str(mesh), "--sigma",
                                    str(sigma), "--length", str(args.length), "--oversampling", str(args.oversampling)],
                                   capture_output=True, text=True, check=True)
                pair[mode] = json.loads(p.stdout.strip().splitlines()[-1])
            yk, yz = (np.asarray(pair[m].pop("y")) for m in ("kl", "zero"))
            runs.append({"sigma": sigma, **{m: pair[m] for m in pair},
                         "max_rel_qoi_difference": float(np.max(np.abs(yk - yz) / np.maximum(np.abs(yz), 1e-300)))})
    print(json.dumps({"machine": machine_info(), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()

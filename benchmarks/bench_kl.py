"""Benchmark of the low-rank KL basis (lvuq.fibers.kl.compute_kl); prints JSON.

Cases: the paper-size LV mesh (meshes/lv-medium.msh, ~4,500 vertices) for
l = 3, 5, 10 cm, and an LV mesh of about 100,000 vertices
(``lv_mesh(n_vertices=100000)``) for l = 3 cm; sigma = 0.1 rad (n_KL does
not depend on sigma).  Each case runs in its own subprocess, so that its
peak resident memory (``ru_maxrss``) is its own; the memory before the KL
computation (mesh loaded) is reported too.  Target for 100k vertices,
l = 3 cm: <= 2 minutes and <= 4 GiB.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_kl.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = [("medium", 3.0), ("medium", 5.0), ("medium", 10.0), (100000, 3.0)]


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def run_case(mesh_name: str, length: float, sigma: float = 0.1) -> dict:
    """One case in this process: load/build the mesh, time compute_kl."""
    from lvuq.fibers.kl import compute_kl

    t0 = time.perf_counter()
    path = ROOT / "meshes" / f"lv-{mesh_name}.msh"
    if path.is_file():
        from lvuq.fem.mesh import read_mesh

        mesh, source = read_mesh(path), str(path.relative_to(ROOT))
    else:
        from lvuq.lv.geometry import lv_mesh

        n = int(mesh_name) if str(mesh_name).isdigit() else None
        mesh = lv_mesh(n_vertices=n) if n else lv_mesh(str(mesh_name))
        source = f"lv_mesh(n_vertices={n})" if n else f"lv_mesh({mesh_name!r})"
    t_mesh = time.perf_counter() - t0
    rss_before = _rss_mib()
    t1 = time.perf_counter()
    basis = compute_kl(mesh, sigma, length)
    wall = time.perf_counter() - t1
    return {
        "mesh": source, "n_vertices": mesh.n_vertices, "n_cells": mesh.n_cells,
        "sigma": sigma, "length": length, "n_kl": basis.n_kl, "rank": basis.rank,
        "tol": basis.tol, "residual": basis.residual,
        "fraction_below_threshold": basis.fraction_below,
        "variance_captured": basis.variance_captured,
        "wall_time_s": wall, "timings_s": basis.timings, "mesh_time_s": t_mesh,
        "peak_rss_mib": _rss_mib(), "rss_before_kl_mib": rss_before,
        "factor_mib": 8 * mesh.n_vertices * basis.rank / 2**20,
        "leading_eigenvalues": [float(v) for v in basis.eigenvalues[: basis.n_kl]],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", default=None, help=argparse.SUPPRESS)
    p.add_argument("--quick", action="store_true", help="only the paper-size mesh")
    args = p.parse_args(argv)
    if args.case:
        mesh_name, length = json.loads(args.case)
        json.dump(run_case(mesh_name, length), sys.stdout)
        return 0
    env = {**os.environ}
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(k, "1")
    results = []
    for mesh_name, length in CASES:
        if args.quick and mesh_name != "medium":
            continue
        out = subprocess.run([sys.executable, __file__, "--case", json.dumps([mesh_name, length])],
                             env=env, capture_output=True, text=True, check=True)
        results.append(json.loads(out.stdout))
    big = [r for r in results if r["n_vertices"] > 50000]
    doc = {"benchmark": "kl", "threads": env["OPENBLAS_NUM_THREADS"], "cases": results}
    if big:
        doc["target_100k_l3"] = {"wall_time_s": big[0]["wall_time_s"], "limit_s": 120.0,
                                 "peak_rss_mib": big[0]["peak_rss_mib"], "limit_mib": 4096.0,
                                 "met": big[0]["wall_time_s"] <= 120 and big[0]["peak_rss_mib"] <= 4096}
    json.dump(doc, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Nominal LV solves (Model A means) per shipped mesh and element: QoIs, dofs, cold and warm solve time (JSON).

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_discretisation.py [--p2-medium]

The warm solve starts from the nominal solution with C = 1.2 kPa (what a worker of a study does).
lv-medium P2 (~100k dofs) takes minutes here and is only run with --p2-medium.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from lvuq.lv.model import LVForwardMap, model_a_means

MESHES = Path(__file__).resolve().parents[1] / "meshes"


def main(argv: list[str]) -> dict:
    cases = [("coarse", "P1"), ("medium", "P1"), ("coarse-l4", "P1"), ("medium-l4", "P1"), ("fine", "P1"),
             ("coarse", "P2")] + ([("medium", "P2")] if "--p2-medium" in argv else [])
    out = {}
    for mesh, element in cases:
        t0 = time.perf_counter()
        fm = LVForwardMap(MESHES / f"lv-{mesh}.msh", element=element)
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        cold = fm.solve(model_a_means())
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        warm = fm.solve(dict(model_a_means(), C=1.2), initial_guess=cold.displacement)
        t_warm = time.perf_counter() - t0
        out[f"lv-{mesh} {element}"] = {"n_vertices": fm.n_vertices, "n_dofs": fm.n_dofs, "build_s": build,
                                        "cold_s": t_cold, "warm_s": t_warm, "converged": cold.converged and warm.converged,
                                        "qoi": cold.qoi}
        print(json.dumps({f"lv-{mesh} {element}": out[f"lv-{mesh} {element}"]}), file=sys.stderr, flush=True)
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=1))

"""Benchmark of the post-processing (lvuq.uq); prints JSON.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_uq.py

1. 16 inputs (the 9 Model A inputs + 7 standard-normal KL coefficients) at
   order 3 (969 terms) on 2 M = 1938 samples of a smooth test function:
   recurrence + basis matrix, least squares with the LOO error, Sobol indices
   (target: fit + Sobol <= 5 s), statistics, and OMP on the same data.
2. Report generation for a Model-A-sized study (9 inputs, 4 QoIs, orders
   1-3 x oversampling 1-2, 50 validation and 200 qmc samples) in a store
   written like tests/conftest_uq.py: analyze_study and write_report.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from lvuq.uq.distributions import to_inputs  # noqa: E402
from lvuq.lv.model import MODEL_A  # noqa: E402
from lvuq.uq.sparse import fit_sparse
from lvuq.uq.pce import (basis_matrix, multi_indices, n_terms,  # noqa: E402
                         recurrence_coefficients, Surrogate)
from lvuq.uq.regression import fit_ols  # noqa: E402
from lvuq.uq.sobol import sobol_indices  # noqa: E402
from lvuq.uq.statistics import surrogate_statistics  # noqa: E402


def model_a_inputs() -> list[dict]:
    return [{"name": k, "distribution": v[0], "mean": v[1], "std": v[2]} for k, v in MODEL_A.items()]


def smooth(x: np.ndarray) -> np.ndarray:
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    w = 1.0 / (1.0 + np.arange(x.shape[1]))
    return np.exp(0.3 * z @ w) + 0.1 * z[:, 0] * z[:, 1] + 0.05 * z[:, 2] ** 3


def bench_fit(out: dict) -> None:
    inputs = model_a_inputs() + [{"name": f"eta_{k}", "distribution": "normal", "mean": 0.0, "std": 1.0}
                                 for k in range(1, 8)]
    d, order = len(inputs), 3
    m = n_terms(order, d)
    n = 2 * m
    x = to_inputs(np.random.default_rng(0).random((n, d)), inputs)
    y = smooth(x)
    t0 = time.perf_counter()
    rec = recurrence_coefficients(inputs, order)
    alphas = multi_indices(order, d)
    t1 = time.perf_counter()
    psi = basis_matrix(x, alphas, rec)
    t2 = time.perf_counter()
    coef, loo = fit_ols(psi, y)
    t3 = time.perf_counter()
    main, total, var = sobol_indices(alphas, coef)
    t4 = time.perf_counter()
    s = Surrogate(alphas, coef, inputs, order, n, {"loo_error": float(loo)})
    stats = surrogate_statistics(s, 100_000, rng=0)
    t5 = time.perf_counter()
    sel, c_omp, loo_omp, corr = fit_sparse(psi, y, "omp")
    t6 = time.perf_counter()
    out["fit_d16_order3"] = {
        "inputs": d, "order": order, "terms": m, "samples": n,
        "recurrence_and_indices_s": t1 - t0, "basis_matrix_s": t2 - t1, "least_squares_loo_s": t3 - t2,
        "sobol_s": t4 - t3, "fit_plus_sobol_s": t4 - t0, "target_s": 5.0,
        "statistics_s": t5 - t4, "statistics_moments_method": stats["moments_method"],
        "loo_error": float(loo), "sum_main": float(np.sum(main)),
        "omp_s": t6 - t5, "omp_terms": int(sel.size), "omp_loo_error": loo_omp,
    }


def bench_report(out: dict) -> None:
    from helpers import make_store

    from lvuq.workflow.analysis import analyze_study
    from lvuq.workflow.report import write_report

    inputs = model_a_inputs()

    def four(x):
        y = smooth(x)
        return np.column_stack([170 * y, 1.1 + 0.1 * y, 0.7 + 0.01 * y ** 2, 126 + 0.5 * x[:, 3]])

    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "s.zarr"
        t0 = time.perf_counter()
        make_store(store, "a", inputs, four, qois=("cavity_volume", "apex_lengthening", "wall_thickness",
                                                   "wall_volume"), orders=(1, 2, 3), oversampling=(1, 2),
                   validation=50, qmc=200, failed=[7, 300], model_name="lv")
        t1 = time.perf_counter()
        analysis = analyze_study(store, "a")
        t2 = time.perf_counter()
        write_report(store, "a", Path(tmp) / "rep", analysis=analysis)
        t3 = time.perf_counter()
        write_report(store, "a", Path(tmp) / "rep2")
        t4 = time.perf_counter()
    out["report_model_a_size"] = {
        "inputs": len(inputs), "qois": 4, "samples": int(analysis["_study"]["n_samples"]),
        "write_store_s": t1 - t0, "analyze_study_s": t2 - t1, "write_report_given_analysis_s": t3 - t2,
        "write_report_with_analysis_s": t4 - t3,
        "chosen": {q: [analysis[q]["order"], analysis[q]["n_samples"]] for q in analysis if q[0] != "_"},
    }


if __name__ == "__main__":
    result: dict = {}
    bench_fit(result)
    bench_report(result)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")

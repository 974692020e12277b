"""Benchmark: calibration of a 9-input study's surrogates to ESS 1,000, and a GP fit on 400 x 9 (one core).

    python benchmarks/bench_calibration.py [--store S --study X [--edv V --edp-mmhg P --v0 V0]] [--out result.json]

Calibration: against one volume (``cavity_volume``) and a 10-point Klotz curve
(``pv_volume[0..9]`` at the study's pressures k p / 10) to an ESS of 1,000 per
parameter, noise std 3 cm^3 on each, the posterior check not included.

With ``--store``/``--study``: a stored, analysed 9-input study with those QoIs
(e.g. Model A with ``pv_points = 10``), copied to a temporary store first (the
chains go there: the given store is left as it is, and a second run samples
anew instead of resuming the first one's chains). The data are then the study's own
scale: EDV (``--edv``) the median of its collocation samples' cavity volume,
EDP (``--edp-mmhg``) its ``[model] pressure`` in mmHg, and the Klotz curve
through them from V0 (``--v0``) the unloaded cavity volume of its mesh (an LV
study; else Klotz's V0 = EDV (0.6 - 0.006 EDP)).

By default a synthetic study built here: the Model A inputs and distributions,
a Klotz-like EDPVR whose stiffness is a product of powers of C, bff, bxx, bfx
and the fiber angles and whose exponent depends on K (the C - b ridge
included), its 330 + 50 samples written to a store and analysed by lvuq (PCE
orders 1-3), against EDV = 140 cm^3 at EDP = 12 mmHg.

GP fit: :func:`lvuq.uq.gp.fit_gp` with the analysis's restarts on 400 x 9: with
``--store`` the study's first 400 collocation samples of ``cavity_volume``,
by default 400 Halton points of the 9 Model A inputs of a smooth
non-polynomial function.

Prints JSON: the machine (``benchmarks/machine.py``), the load average at start and end, the data, the calibration's wall time, sampling time, steps, walkers,
smallest ESS, largest tau, acceptance; the GP fit's time and LOO error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine_info  # noqa: E402

EDV, EDP = 140.0, 12.0


def _inputs() -> list[dict]:
    from lvuq.lv.model import MODEL_A

    out = []
    for name, (kind, mean, std, _) in MODEL_A.items():
        out.append({"name": name, "distribution": kind, "mean": float(mean), "std": float(std)})
    return out


def _model(x: np.ndarray) -> np.ndarray:
    """(n, 9) Model A inputs -> cavity volume and 10 volumes of a Klotz-like EDPVR (cm^3)."""
    from lvuq.uq.klotz import A_N, B_N, MMHG_KPA, klotz_v0, klotz_v30

    c, bff, bxx, bfx, k = x[:, 4], x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    ang = 1 + 0.004 * (x[:, 5] - 60) - 0.003 * (x[:, 6] + 60) + 0.001 * (x[:, 7] + 60) + 0.001 * (x[:, 8] - 20)
    stiff = (c / 1.1) * (bff / 6.6) ** 0.35 * (bxx / 4.0) ** 0.1 * (bfx / 2.6) ** 0.05 * ang
    expo = B_N * (k / 10.0) ** 0.08
    v0, v30 = klotz_v0(EDV, EDP), klotz_v30(EDV, EDP)
    p = np.arange(1, 11) * 0.2 / MMHG_KPA
    v = v0 + (v30 - v0) * (p[None] / (A_N * stiff[:, None])) ** (1.0 / expo[:, None])
    return np.column_stack([v[:, -1], v])


def _synthetic_store(folder: Path) -> tuple[Path, str]:
    """A 9-input study of :func:`_model` (Model A's input names and distributions), analysed by lvuq."""
    import hashlib

    import zarr
    from zarr.storage import LocalStore

    from lvuq.sweep.samples import unit_points
    from lvuq.uq.distributions import to_inputs
    from lvuq.workflow.analysis import analyze_study

    inputs = _inputs()
    qois = ["cavity_volume"] + [f"pv_volume[{k}]" for k in range(10)]
    xs = [to_inputs(unit_points("halton", 9, r, 0, n), inputs) for r, n in ((0, 330), (1, 50))]
    x = np.concatenate(xs)
    role = np.concatenate([np.zeros(330, np.int8), np.ones(50, np.int8)])
    idx = np.concatenate([np.arange(330), np.arange(50)])
    y = _model(x)
    n = len(x)
    store = folder / "bench.zarr"
    g = zarr.open_group(store=LocalStore(store), mode="a", zarr_format=3).create_group("model-a")
    for name, data, dims, dtype in (("sample", np.arange(n), ["sample"], "int64"), ("x", x, ["sample", "input"], "float64"),
                                    ("role", role, ["sample"], "int8"), ("role_index", idx, ["sample"], "int64"),
                                    ("y", y, ["sample", "qoi"], "float64"), ("status", np.full(n, 2, np.int8), ["sample"], "int8"),
                                    ("error", np.full(n, ""), ["sample"], str)):
        a = g.create_array(name, shape=data.shape, dtype=dtype, dimension_names=dims)
        a[...] = data
    for name, values in (("input", [s["name"] for s in inputs]), ("qoi", qois)):
        a = g.create_array(name, shape=(len(values),), dtype=str, dimension_names=[name])
        a[...] = np.array(values)
    spec = {"study": {"name": "model-a", "model": "lv"}, "model": {"pressure": 2.0}, "inputs": inputs,
            "design": {"orders": [1, 2, 3], "oversampling": [1.5], "validation": 50, "qmc": 0}}
    g.attrs.update({"lvuq_format": 1, "study": "model-a", "model": "lv", "spec": spec, "inputs": inputs, "qois": qois,
                    "spec_hash": hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest(),
                    "design": dict(spec["design"], counts={"collocation": 330, "validation": 50, "qmc": 0}),
                    "n_samples": n, "fixed": {}})
    analyze_study(store, "model-a")
    return store, "model-a"


def stored_data(store: Path, study: str, edv: float | None, edp: float | None, v0: float | None) -> dict:
    """EDV, EDP (mmHg) and V0 of the Klotz data for a stored study (see the module docstring); given values kept."""
    from lvuq.uq.klotz import MMHG_KPA
    from lvuq.workflow.analysis import load_study_data

    data, attrs, _ = load_study_data(store, study)
    model = (attrs.get("spec") or {}).get("model") or {}
    if edv is None:
        use = data.collocation & data.usable
        edv = float(np.median(data.y[use, list(data.qois).index("cavity_volume")]))
    if edp is None:
        edp = float(model.get("pressure", 2.0)) / MMHG_KPA
    if v0 is None and attrs.get("model") == "lv" and model.get("mesh"):
        from lvuq.lv.frame import load_lv_mesh
        from lvuq.lv.qoi import LVGeometry, lv_qois

        mesh = load_lv_mesh(model["mesh"], model.get("units", "cm"), model.get("groups")).mesh
        v0 = float(lv_qois(LVGeometry.from_mesh(mesh), mesh.points)["cavity_volume"])
    return {"edv": edv, "edp_mmhg": edp, "v0": v0}


def copy_study(store: Path, study: str, folder: Path) -> Path:
    """The study's group (and the store's root metadata) copied to ``folder``: the calibration's chains go
    there, so the given store is not changed and every run samples from zero instead of resuming."""
    import shutil

    if not (store / study / "zarr.json").is_file():
        raise SystemExit(f"{store}: no study {study!r}")
    dest = folder / "store.zarr"
    dest.mkdir()
    shutil.copy2(store / "zarr.json", dest / "zarr.json")
    shutil.copytree(store / study, dest / study)
    return dest


def bench_calibration(store: Path, study: str, folder: Path, edv: float, edp_mmhg: float, v0: float | None) -> dict:
    from lvuq.workflow.calibrate import run_calibration

    cal = folder / "cal.toml"
    v0_key = "" if v0 is None else f", v0 = {v0!r}"
    cal.write_text(f'[calibration]\nname = "bench"\nstudy = "{study}"\nstore = "{store}"\n\n[data]\n'
                   f'cavity_volume = {{value = {edv!r}, std = 3.0}}\n'
                   f'klotz = {{volume = {edv!r}, pressure_mmHg = {edp_mmhg!r}, std = 3.0{v0_key}}}\n\n[sampler]\nseed = 0\n')
    t0 = time.perf_counter()
    doc = run_calibration(cal, report_dir=folder / "report")
    wall = time.perf_counter() - t0
    ess = [e["ess"] for e in doc["posterior"].values()]
    return {"data": {"edv": round(edv, 3), "edp_mmhg": round(edp_mmhg, 3), "v0": None if v0 is None else round(v0, 3)},
            "wall_time_s": round(wall, 2), "sample_time_s": round(doc["sampler"]["sample_time"], 2),
            "steps": doc["sampler"]["steps"], "walkers": doc["sampler"]["walkers"], "status": doc["status"],
            "min_ess": round(min(ess)), "max_tau": round(max(doc["autocorrelation_time"].values()), 1),
            "acceptance_fraction": round(doc["acceptance_fraction"], 3), "observations": len(doc["observations"]),
            "inputs": len(doc["posterior"]), "target_wall_time_s": 60}


def _gp_data(store: Path | None, study: str | None, n: int) -> tuple[np.ndarray, np.ndarray, list, str]:
    """400 x 9 training data: the stored study's first collocation samples of cavity_volume, else synthetic."""
    if store is None:
        from lvuq.sweep.samples import unit_points
        from lvuq.uq.distributions import to_inputs

        inputs = _inputs()
        x = to_inputs(unit_points("halton", 9, 0, 0, n), inputs)
        return x, _model(x)[:, 0] + 2.0 * np.sin(x[:, 5] / 10.0), inputs, "synthetic (Halton)"
    from lvuq.workflow.analysis import load_study_data

    data, _, _ = load_study_data(store, study)
    rows = np.flatnonzero(data.collocation & data.usable)
    rows = rows[np.argsort(data.collocation_index[rows], kind="stable")][:n]
    return data.x[rows], data.y[rows, list(data.qois).index("cavity_volume")], data.inputs, "stored cavity_volume"


def bench_gp(store: Path | None = None, study: str | None = None, n: int = 400) -> dict:
    from lvuq.uq.gp import fit_gp
    from lvuq.uq.selection import GP_RESTARTS

    x, y, inputs, what = _gp_data(store, study, n)
    t0 = time.perf_counter()
    gp = fit_gp(x, y, inputs, restarts=GP_RESTARTS, rng=0)
    return {"fit_time_s": round(time.perf_counter() - t0, 2), "data": what, "n": len(x), "d": x.shape[1],
            "restarts": GP_RESTARTS, "loo_error": gp.errors["loo_error"], "target_fit_time_s": 30}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default=None, help="a store with an analysed 9-input study (default: synthetic)")
    ap.add_argument("--study", default=None)
    ap.add_argument("--edv", type=float, default=None, help="with --store: measured volume, cm^3 (default: the "
                    "median of the study's cavity_volume)")
    ap.add_argument("--edp-mmhg", type=float, default=None, help="with --store: its pressure, mmHg (default: the "
                    "study's [model] pressure)")
    ap.add_argument("--v0", type=float, default=None, help="with --store: the Klotz curve's V0, cm^3 (default: the "
                    "mesh's unloaded cavity volume)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()
    if bool(args.store) != bool(args.study):
        ap.error("--store and --study go together")
    if not args.store and (args.edv, args.edp_mmhg, args.v0) != (None, None, None):
        ap.error("--edv, --edp-mmhg and --v0 need --store")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        if args.store:
            store, study = Path(args.store).resolve(), args.study
            klotz = stored_data(store, study, args.edv, args.edp_mmhg, args.v0)
            store = copy_study(store, study, folder)
        else:
            store, study = _synthetic_store(folder)
            klotz = {"edv": EDV, "edp_mmhg": EDP, "v0": None}
        setup = time.perf_counter() - t0
        load = list(os.getloadavg())
        out = {"machine": machine_info(), "cores_used": 1, "load_average_start": load,
               "study": "synthetic 9-input Model A EDPVR" if not args.store else f"{Path(args.store).resolve()}/{study}",
               "setup_s": round(setup, 1), "calibration": bench_calibration(store, study, folder, **klotz),
               "gp_fit": bench_gp(store if args.store else None, study)}
        out["load_average_end"] = list(os.getloadavg())
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()

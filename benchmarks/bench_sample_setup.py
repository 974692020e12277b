"""The work of a sweep sample around its Newton updates, part by part, in one process; prints JSON.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_sample_setup.py [--mesh meshes/lv-medium.msh]
        [--element P1] [--repeats 20] [--samples 30]

- ``frames``: the fiber frames, their signs and the basis gradients in them
  for one sample's fiber angles (what a sample's problem is built from),
  compiled (:func:`lvuq.mechanics.kernels.fiber_frame`) against the numpy
  reference, alternating, best of ``--repeats``;
- ``problem``: building a sample's whole problem (``LVForwardMap.problem``
  with new fiber angles), best of ``--repeats``;
- ``wall_volume``: the wall volume of a deformed state as the sum over the
  wall's boundary triangles (what :func:`lvuq.lv.qoi.lv_qois` does) against
  the sum of the cells' signed volumes, alternating, best of ``--repeats``;
- ``residuals_per_sample``: residual assemblies per sample over one
  worker's share of a Model A sweep (``bench_sweep_factors.py``'s study,
  ``--samples`` collocation points, every second in near-first order), with
  the chosen start's residual handed to Newton (lvuq's way) and without
  (:meth:`~lvuq.mechanics.problem.MechanicsProblem.keep_residual` switched
  off), and the CPU seconds of one residual assembly;
- ``moved_facets``: a shape study's sample moves the vertices, and its
  problem needs the ENDO and BASE facet spaces at the new positions: built
  afresh against built on the kept :class:`~lvuq.fem.boundary.FacetTopology`
  (lvuq's way), alternating, best of ``--repeats`` (the ellipsoid family's
  lv-medium template, cavity volume +6%).

Best-of times in one process, alternating, so that the host's drift
between runs does not enter the comparison.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _alternate(fns: dict, repeats: int) -> dict:
    best = {k: float("inf") for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            best[k] = min(best[k], _best(fn, 1))
    return {k: round(v * 1e3, 3) for k, v in best.items()}


def _parts(mesh: str, element: str, repeats: int) -> dict:
    import numpy as np

    from lvuq.fem.mesh import signed_volumes
    from lvuq.lv.model import LVForwardMap, model_a_means
    from lvuq.lv.qoi import lv_qois
    from lvuq.mechanics.problem import _frames

    fm = LVForwardMap(mesh, element=element)
    p = model_a_means()
    angles = dict(p, alpha_endo=p["alpha_endo"] + 3.0, beta_epi=p["beta_epi"] - 2.0)
    pb = fm.problem(angles)
    field = fm.fibers(angles)
    fields = np.concatenate([field.f, field.s, field.n], axis=1)
    frames = _alternate({"numpy_ms": lambda: _frames(pb.space, fields, "numpy"),
                         "compiled_ms": lambda: _frames(pb.space, fields, "numba")}, repeats)
    k = [0]

    def build():
        k[0] += 1
        fm.problem(dict(angles, alpha_endo=angles["alpha_endo"] + 1e-3 * k[0]))

    problem_ms = round(_best(build, repeats) * 1e3, 3)
    u = fm.solve(p).displacement
    x = fm.mesh.points + pb.vertex_displacement(u)
    geometry = fm.geometry
    wall = _alternate({"cells_ms": lambda: signed_volumes(x, geometry.cells).sum(),
                       "surface_ms": lambda: lv_qois(geometry, x)}, repeats)
    wall["note"] = "surface_ms is all four QoIs (lv_qois), cells_ms the cells' sum alone"
    wall["relative_difference"] = float(abs(lv_qois(geometry, x)["wall_volume"] / signed_volumes(x, geometry.cells).sum()
                                            - 1.0))
    w = pb.to_basis(pb.apply_dirichlet(u, 1.0))
    residual_ms = round(_best(lambda: pb.residual(pb.from_basis(w), 1.0, magnitude=True), repeats) * 1e3, 3)
    return {"frames": frames, "problem_ms": problem_ms, "wall_volume": wall, "residual_ms": residual_ms}


def _moved_facets(element: str, repeats: int) -> dict:
    from dataclasses import replace

    from lvuq.fem.assembly import Space
    from lvuq.fem.boundary import FacetSpace
    from lvuq.lv.ellipsoid import EllipsoidFamily

    family = EllipsoidFamily("medium")
    mesh = family.mesh()
    space = Space(mesh, element)
    moved = space.moved(replace(mesh, points=family.points(dict(family.defaults(), cavity_volume_0=180.0))))
    groups = [mesh.facet_group(g) for g in ("ENDO", "BASE")]
    kept = [FacetSpace(space, t).topology for t in groups]
    return _alternate({"afresh_ms": lambda: [FacetSpace(moved, t) for t in groups],
                       "kept_topology_ms": lambda: [FacetSpace(moved, t, topology=k) for t, k in zip(groups, kept)]},
                      repeats)


def _residuals(mesh: str, samples: int) -> dict:
    import numpy as np

    from bench_scaling import study_file
    from lvuq.mechanics import problem as P
    from lvuq.sweep import models
    from lvuq.sweep.runner import near_first
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.design import design_rows
    from lvuq.workflow.studyfile import load_study

    count = [0]
    residual, keep = P.MechanicsProblem.residual, P.MechanicsProblem.keep_residual

    def counted(self, *a, **kw):
        count[0] += 1
        return residual(self, *a, **kw)

    P.MechanicsProblem.residual = counted
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        study = load_study(study_file(Path(tmp), Path(mesh), samples, "sweep", shift=0.1))
        x = design_rows(study).x
        task = models.task_spec(study, Path(tmp) / "unused.zarr", len(x))
        order = near_first(np.arange(len(x)), x)[::2]
        for name, kept in (("kept", keep), ("assembled", lambda self, *a: None)):
            P.MechanicsProblem.keep_residual = kept
            models.clear_caches()
            warm_up(task)
            count[0] = 0
            ys = [models.evaluate(task, list(x[i])).y for i in order]
            out[name] = {"residuals_per_sample": round(count[0] / len(order), 3), "y": ys}
    P.MechanicsProblem.residual, P.MechanicsProblem.keep_residual = residual, keep
    a, b = np.array(out["kept"].pop("y")), np.array(out["assembled"].pop("y"))
    out["max_qoi_rel_diff"] = float(np.max(np.abs(a - b) / np.abs(b)))
    out["samples"] = len(order)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "lv-medium.msh"))
    ap.add_argument("--element", default="P1")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--samples", type=int, default=30)
    args = ap.parse_args()
    from machine import machine_info

    out = {"machine": machine_info(), "mesh": args.mesh, "element": args.element,
           **_parts(args.mesh, args.element, args.repeats), "moved_facets": _moved_facets(args.element, args.repeats)}
    if args.element == "P1":
        out["sweep"] = _residuals(args.mesh, args.samples)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

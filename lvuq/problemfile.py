"""The problem file of one forward solve (``lvuq solve PROBLEM.toml``, SPEC 4.6).

:func:`load_problem_file` validates the file (unknown keys, negative
stiffness, bad component index, unknown element, missing mesh, ... each a
one-line :class:`~lvuq.errors.ProblemFileError`), :func:`solve_problem` runs
it and returns the JSON summary.

``units = "mm"`` (or "m", default "cm") gives the mesh's length unit: the
solver works in cm, so the material, pressures (kPa) and Robin stiffness
(kPa/cm) keep their SPEC units and the QoIs are cm / cm^3, while the lengths
that refer to the mesh stay in its units: probes (given and reported),
Dirichlet values, the VTU points and displacement. ``[groups]`` maps the LV
group names to the mesh's names or gmsh physical tags (``ENDO =
"endocardium"``, ``BASE = 6``); missing LV rings, apex points and MYOCARDIUM
are derived (:mod:`lvuq.fem.groups`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lvuq.errors import ProblemFileError
from lvuq.tomlcheck import check_keys, get_list, get_number, get_table, load_toml

__all__ = ["ProblemSpec", "load_problem_file", "solve_problem", "solve_problem_file"]

log = logging.getLogger(__name__)

ELEMENTS = ("P1", "P2")
MATERIAL_KEYS = ("C", "K", "bff", "bxx", "bfx")
LDRB_KEYS = ("alpha_endo", "alpha_epi", "beta_endo", "beta_epi")
TOP_KEYS = ("mesh", "element", "material", "fibers", "dirichlet", "pressure", "robin", "solver", "output",
            "units", "groups")
SOLVER_KEYS = ("load_steps", "max_iterations", "rtol", "atol", "careful", "initial_guess")
OUTPUT_KEYS = ("probes", "vtu", "qoi")


@dataclass(frozen=True)
class ProblemSpec:
    """A validated problem file; paths are resolved against the file's folder."""

    path: Path
    mesh: Path
    element: str
    material: dict
    fibers: dict
    dirichlet: list = field(default_factory=list)   # (boundary, components, value, normal)
    pressure: list = field(default_factory=list)    # (boundary, value, follower)
    robin: list = field(default_factory=list)       # (boundary, stiffness)
    solver: dict = field(default_factory=dict)
    probes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vtu: Path | None = None
    qoi: bool | None = None
    units: str = "cm"                               # length unit of the mesh (and of probes, Dirichlet values)
    groups: dict = field(default_factory=dict)      # LV group name -> mesh group name or gmsh tag


def load_problem_file(path: Path) -> ProblemSpec:
    """Read and validate a problem file (SPEC 4.6)."""
    path = Path(path)
    E = ProblemFileError
    doc = load_toml(path, E)
    check_keys(doc, TOP_KEYS, "", path, E)
    base = path.parent

    if "mesh" not in doc:
        raise E(f"{path}: missing key 'mesh' (path of the mesh file, relative to the problem file)")
    if not isinstance(doc["mesh"], str):
        raise E(f"{path}: key 'mesh' must be a path string, got {doc['mesh']!r}")
    mesh = (base / doc["mesh"]).resolve()
    if not mesh.is_file():
        raise E(f"{path}: key 'mesh': file not found: {doc['mesh']!r} (looked at {mesh})")

    units, groups = _units_groups(doc, path)
    element = doc.get("element", "P1")
    if element not in ELEMENTS:
        raise E(f"{path}: key 'element' = {element!r} is unknown; allowed: {', '.join(ELEMENTS)}")

    mat = get_table(doc, "material", "", path, E)
    check_keys(mat, MATERIAL_KEYS, "material", path, E)
    material = {k: float(get_number(mat, k, "material", path, E, positive=True)) for k in MATERIAL_KEYS}

    fibers = _fibers(get_table(doc, "fibers", "", path, E), base, path)

    dirichlet = []
    for i, bc in enumerate(get_list(doc, "dirichlet", "", path, E)):
        where = f"dirichlet[{i}]"
        _table(bc, where, path)
        check_keys(bc, ("boundary", "components", "value", "normal"), where, path, E)
        normal = bc.get("normal", False)
        if not isinstance(normal, bool):
            raise E(f"{path}: key '{where}.normal' must be true or false, got {normal!r}")
        if normal and ("components" in bc or bc.get("value", 0.0) != 0.0):
            raise E(f"{path}: '{where}': normal = true constrains u . N = 0 and excludes 'components' and a nonzero 'value'")
        comps = bc.get("components", [0, 1, 2])
        if not isinstance(comps, list) or not comps or any(
                isinstance(c, bool) or not isinstance(c, int) or c not in (0, 1, 2) for c in comps):
            raise E(f"{path}: key '{where}.components' = {comps!r}: components are a list of 0, 1, 2 (x, y, z)")
        value = bc.get("value", 0.0)
        if isinstance(value, list):
            if len(value) != len(comps) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
                raise E(f"{path}: key '{where}.value' = {value!r}: one number per component")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise E(f"{path}: key '{where}.value' = {value!r}: a number or a list of numbers")
        dirichlet.append((_boundary(bc, where, path), tuple(comps), value, normal))

    pressure = []
    for i, bc in enumerate(get_list(doc, "pressure", "", path, E)):
        where = f"pressure[{i}]"
        _table(bc, where, path)
        check_keys(bc, ("boundary", "value", "follower"), where, path, E)
        follower = bc.get("follower", True)
        if not isinstance(follower, bool):
            raise E(f"{path}: key '{where}.follower' must be true or false, got {follower!r}")
        pressure.append((_boundary(bc, where, path), float(get_number(bc, "value", where, path, E)), follower))

    robin = []
    for i, bc in enumerate(get_list(doc, "robin", "", path, E)):
        where = f"robin[{i}]"
        _table(bc, where, path)
        check_keys(bc, ("boundary", "stiffness"), where, path, E)
        robin.append((_boundary(bc, where, path),
                      float(get_number(bc, "stiffness", where, path, E, nonnegative=True))))

    sol = get_table(doc, "solver", "", path, E)
    check_keys(sol, SOLVER_KEYS, "solver", path, E)
    solver: dict[str, Any] = {}
    if "load_steps" in sol:
        solver["load_steps"] = int(get_number(sol, "load_steps", "solver", path, E, integer=True, minimum=1))
    if "max_iterations" in sol:
        solver["max_iterations"] = int(get_number(sol, "max_iterations", "solver", path, E, integer=True, minimum=1))
    for key in ("rtol", "atol"):
        if key in sol:
            solver[key] = float(get_number(sol, key, "solver", path, E, positive=True))
    if "careful" in sol:
        if not isinstance(sol["careful"], bool):
            raise E(f"{path}: key 'solver.careful' must be true or false, got {sol['careful']!r}")
        solver["careful"] = sol["careful"]
    if "initial_guess" in sol:
        guess = (base / str(sol["initial_guess"])).resolve()
        if not guess.is_file():
            raise E(f"{path}: key 'solver.initial_guess': file not found: {sol['initial_guess']!r}")
        solver["initial_guess"] = guess

    out = get_table(doc, "output", "", path, E)
    check_keys(out, OUTPUT_KEYS, "output", path, E)
    probes = out.get("probes", [])
    try:
        probes_arr = np.asarray(probes, dtype=float).reshape(-1, 3) if len(probes) else np.zeros((0, 3))
        if probes and any(len(p) != 3 for p in probes):
            raise ValueError
    except (TypeError, ValueError):
        raise E(f"{path}: key 'output.probes' = {probes!r}: a list of [x, y, z] points") from None
    vtu = out.get("vtu")
    if vtu is not None and not isinstance(vtu, str):
        raise E(f"{path}: key 'output.vtu' must be a path string, got {vtu!r}")
    qoi = out.get("qoi")
    if qoi is not None and not isinstance(qoi, bool):
        raise E(f"{path}: key 'output.qoi' must be true or false, got {qoi!r}")

    return ProblemSpec(path=path, mesh=mesh, element=element, material=material, fibers=fibers,
                       dirichlet=dirichlet, pressure=pressure, robin=robin, solver=solver,
                       probes=probes_arr, vtu=(base / vtu).resolve() if vtu else None, qoi=qoi,
                       units=units, groups=groups)


def _units_groups(doc: dict, path: Path) -> tuple[str, dict]:
    """``units`` (length unit of the mesh) and ``[groups]`` (LV name -> mesh name or gmsh tag)."""
    from lvuq.fem.groups import LV_GROUPS
    from lvuq.fem.units import to_cm

    units = doc.get("units", "cm")
    to_cm(units, str(path), ProblemFileError)
    groups = get_table(doc, "groups", "", path, ProblemFileError)
    check_keys(groups, LV_GROUPS, "groups", path, ProblemFileError)
    for k, v in groups.items():
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise ProblemFileError(f"{path}: groups.{k} = {v!r}: a group name of the mesh or a gmsh "
                                   f"physical tag (integer)")
    return units, dict(groups)


def _table(bc, where: str, path: Path) -> None:
    if not isinstance(bc, dict):
        raise ProblemFileError(f"{path}: '{where}' must be a table, got {bc!r}")


def _boundary(bc: dict, where: str, path: Path) -> str:
    name = bc.get("boundary")
    if not isinstance(name, str) or not name:
        raise ProblemFileError(f"{path}: key '{where}.boundary' must be a physical name of the mesh, got {name!r}")
    return name


def _fibers(fib: dict, base: Path, path: Path) -> dict:
    E = ProblemFileError
    check_keys(fib, ("constant", "ldrb", "file"), "fibers", path, E)
    if len(fib) > 1:
        raise E(f"{path}: table 'fibers' takes one of constant, ldrb, file; got {', '.join(fib)}")
    if not fib:
        return {"constant": {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]}}
    if "constant" in fib:
        c = fib["constant"]
        if not isinstance(c, dict):
            raise E(f"{path}: key 'fibers.constant' must be a table {{f = [..], s = [..], n = [..]}}, got {c!r}")
        check_keys(c, ("f", "s", "n"), "fibers.constant", path, E)
        for k in ("f", "s", "n"):
            v = c.get(k)
            if v is None:
                raise E(f"{path}: missing key 'fibers.constant.{k}'")
            if not isinstance(v, list) or len(v) != 3 or any(
                    isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                raise E(f"{path}: key 'fibers.constant.{k}' = {v!r}: a vector of three numbers")
        return {"constant": {k: [float(x) for x in c[k]] for k in ("f", "s", "n")}}
    if "ldrb" in fib:
        c = fib["ldrb"]
        if not isinstance(c, dict):
            raise E(f"{path}: key 'fibers.ldrb' must be a table of angles, got {c!r}")
        check_keys(c, LDRB_KEYS, "fibers.ldrb", path, E)
        defaults = {"alpha_endo": 50.0, "alpha_epi": -40.0, "beta_endo": -65.0, "beta_epi": 25.0}
        angles = {k: float(get_number(c, k, "fibers.ldrb", path, E, default=defaults[k])) for k in LDRB_KEYS}
        for k, v in angles.items():
            if abs(v) > 180:
                raise E(f"{path}: key 'fibers.ldrb.{k}' = {v!r}: angles are degrees in [-180, 180]")
        return {"ldrb": angles}
    f = fib["file"]
    if not isinstance(f, str):
        raise E(f"{path}: key 'fibers.file' must be a path string, got {f!r}")
    fpath = (base / f).resolve()
    if not fpath.is_file():
        raise E(f"{path}: key 'fibers.file': file not found: {f!r}")
    return {"file": fpath}


def solve_problem_file(path: Path) -> dict:
    """Load, validate and solve a problem file; returns the JSON summary."""
    return solve_problem(load_problem_file(path))


def _fiber_field(spec: ProblemSpec, mesh):
    from lvuq.fibers.fields import constant_field, read_field

    if "constant" in spec.fibers:
        c = spec.fibers["constant"]
        try:
            return constant_field(mesh, c["f"], c["s"], c["n"])
        except ValueError as exc:
            raise ProblemFileError(f"{spec.path}: key 'fibers.constant': {exc}") from None
    if "ldrb" in spec.fibers:  # in the LV frame, so that the fibers do not depend on the mesh's orientation
        from lvuq.lv.frame import ldrb_in_lv_frame

        return ldrb_in_lv_frame(mesh, **spec.fibers["ldrb"])
    return read_field(spec.fibers["file"], mesh)


def solve_problem(spec: ProblemSpec) -> dict:
    """Run one forward solve and return the JSON summary (SPEC 4.6).

    The summary holds ``converged``, ``reason``, ``probes`` (deformed
    positions of the reference probe points, in order), ``qoi`` (the four LV
    QoIs of the loaded state, when the mesh has the LV groups) and
    ``reference_qoi``, the Newton iterations and load factors per step, the
    time spent in assembly and linear solves and the wall time.
    """
    from lvuq.mechanics.guccione import Guccione
    from lvuq.mechanics.solution import solve
    from lvuq.mechanics.problem import Dirichlet, MechanicsProblem, Pressure, Robin

    t0 = time.perf_counter()
    scale, mesh = _mesh_in_cm(spec)
    spec = _lengths_in_cm(spec, scale)
    for kind, bcs in (("dirichlet", spec.dirichlet), ("pressure", spec.pressure), ("robin", spec.robin)):
        for i, bc in enumerate(bcs):
            if bc[0] not in mesh.facets:
                mesh.facet_group(bc[0])  # raises MeshError listing the known names
    fib = _fiber_field(spec, mesh)
    bcs: list = [Dirichlet(b, c, v if not isinstance(v, list) else _component_values(c, v), normal=n)
                 for b, c, v, n in spec.dirichlet]
    bcs += [Pressure(b, v, follower=f) for b, v, f in spec.pressure]
    bcs += [Robin(b, k) for b, k in spec.robin]
    problem = MechanicsProblem(mesh, Guccione(**spec.material), (fib.f, fib.s, fib.n), spec.element, bcs)
    u0 = None
    if "initial_guess" in spec.solver:
        u0 = _read_initial_guess(spec, problem.n_dofs)
    options = {k: spec.solver[k] for k in ("rtol", "atol", "max_iterations", "careful") if k in spec.solver}
    sol = solve(problem, u0=u0, load_steps=spec.solver.get("load_steps", 10), **options)

    summary: dict[str, Any] = {
        "converged": bool(sol.converged),
        "reason": sol.reason,
        "element": spec.element,
        "n_vertices": mesh.n_vertices,
        "n_cells": mesh.n_cells,
        "n_dofs": problem.n_dofs,
        "load_factor": sol.load_factor,
        "load_factors": sol.load_factors,
        "newton_iterations": sol.newton_iterations,
        "total_newton_iterations": sol.total_iterations,
        "failed_steps": sol.failed_steps,
        "warm_start": sol.warm_start,
        "units": spec.units,
        "probes": (problem.deformed_points(sol.u, spec.probes) / scale).tolist() if len(spec.probes) else [],
    }
    lv = all(g in mesh.facets for g in ("BASE", "ENDO", "EPI")) if spec.qoi is None else spec.qoi
    if lv:
        from lvuq.lv.qoi import LVGeometry, lv_qois

        geometry = LVGeometry.from_mesh(mesh)
        summary["reference_qoi"] = lv_qois(geometry, mesh.points)
        # a failed solve is never reported as numbers (its last state is at a partial load)
        summary["qoi"] = (lv_qois(geometry, mesh.points + problem.vertex_displacement(sol.u))
                          if sol.converged else None)
    if spec.vtu is not None:
        write_solution_vtu(problem, sol.u, fib, spec.vtu, length_scale=scale)
        summary["vtu"] = str(spec.vtu)
    summary["assembly_time"] = sol.assembly_time
    summary["linear_time"] = sol.linear_time
    summary["wall_time"] = time.perf_counter() - t0
    return summary


def _mesh_in_cm(spec: ProblemSpec):
    """(cm per mesh unit, the mesh in cm with the ``[groups]`` mapping applied and LV groups derived)."""
    from lvuq.fem.groups import map_groups
    from lvuq.fem.mesh import read_mesh
    from lvuq.fem.units import mesh_in_cm, to_cm

    mesh = map_groups(read_mesh(spec.mesh), spec.groups, f"{spec.path}: [groups]")
    return to_cm(spec.units), mesh_in_cm(mesh, spec.units)


def _lengths_in_cm(spec: ProblemSpec, scale: float) -> ProblemSpec:
    """The spec with its lengths (probes, prescribed displacements) converted from mesh units to cm."""
    from dataclasses import replace

    if scale == 1.0:
        return spec

    def cm(v):
        return [x * scale for x in v] if isinstance(v, list) else v * scale

    return replace(spec, probes=spec.probes * scale,
                   dirichlet=[(bc[0], bc[1], cm(bc[2]), *bc[3:]) for bc in spec.dirichlet])


def _component_values(components, values) -> float:
    # Dirichlet takes one value for all its components; a list becomes a callable.
    vals = np.zeros(3)
    vals[list(components)] = values

    def value(points):
        return np.broadcast_to(vals, (len(points), 3))

    return value


def _read_initial_guess(spec: ProblemSpec, n_dofs: int) -> np.ndarray:
    path = spec.solver["initial_guess"]
    try:
        with np.load(path) as data:
            u = np.asarray(data["u"], dtype=float).ravel()
    except (OSError, KeyError, ValueError) as exc:
        raise ProblemFileError(f"{spec.path}: key 'solver.initial_guess': {path}: needs an .npz with array 'u': {exc}") from None
    if u.size != n_dofs:
        raise ProblemFileError(f"{spec.path}: key 'solver.initial_guess': {path} has {u.size} values; the problem has {n_dofs} dofs")
    return u


def write_solution_vtu(problem, u: np.ndarray, fibers, path: Path, length_scale: float = 1.0) -> None:
    """Write a solution for ParaView: point data u, f, s, n; cell data J, Cauchy stress, fiber stress.

    The file is written on the linear mesh (for P2, the vertex values of u);
    stresses are cell means of the quadrature values (kPa). Points and u are
    divided by ``length_scale`` (cm per mesh unit): the file's units.
    """
    import meshio

    mesh = problem.mesh
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sigma = problem.cauchy_stress(u).reshape(mesh.n_cells, 9)
    out = meshio.Mesh(
        mesh.points / length_scale,
        [("tetra", mesh.cells)],
        point_data={"u": problem.vertex_displacement(u) / length_scale, "f": fibers.f, "s": fibers.s, "n": fibers.n},
        cell_data={"J": [problem.cell_J(u)], "cauchy_stress": [sigma],
                   "fiber_stress": [problem.fiber_stress(u)],
                   "von_mises": [_von_mises(sigma.reshape(-1, 3, 3))]},
    )
    out.write(path)


def _von_mises(s: np.ndarray) -> np.ndarray:
    dev = s - np.trace(s, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3)
    return np.sqrt(1.5 * np.einsum("cij,cij->c", dev, dev))

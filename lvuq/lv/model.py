"""The LV forward model: Model A parameters (+ fiber perturbation) -> QoIs.

One :class:`LVForwardMap` per mesh and element holds everything that does
not change between samples: the mesh, its LV geometry (long axis, rings,
apex points), the finite-element space (sparsity pattern, shape-function
gradients) and a linear solver whose factorisation is reused from sample to
sample. :meth:`LVForwardMap.solve` builds the fibers (LDRB with the sample's
angles, optionally rotated by a random-field perturbation), the material
(Guccione by default; any law of :mod:`lvuq.mechanics.laws`, its parameters
by name, :func:`material_inputs`) and the boundary conditions of the original study,
solves, and returns the QoIs at the loaded state: by default the four of the original study, else those chosen
with ``qois`` from :data:`lvuq.lv.catalogue.CATALOGUE` (strains, stresses,
twist), the pressure-volume curve ``pv_volume`` (``pv_points``) and a user
function's (``qoi_function``); :mod:`lvuq.lv.outputs` computes them.

Boundary conditions (as in the original study): a follower pressure ``pressure`` (kPa) on
ENDO; on BASE a Robin spring ``base_spring`` (kPa/cm) on the full
displacement and the long-axis component clamped.

User meshes: any orientation, position and length unit (``units``), other
group names or gmsh tags (``groups``), rings / apex points / MYOCARDIUM
derived when absent. The map computes on the mesh moved rigidly into the
canonical LV frame (:mod:`lvuq.lv.frame`: z = base normal, base at z = 0),
where the long-axis clamp is the z component; the QoIs do not depend on the
frame, displacements map back with ``self.frame.vectors_to_mesh``.
:func:`check_lv_mesh` is the cheap pre-flight check of a mesh.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from lvuq.errors import InputError, MeshError, did_you_mean
from lvuq.fem.elements import ELEMENTS
from lvuq.fibers.fields import DEFAULT_ANGLES
from lvuq.lv.qoi import QOI_NAMES

__all__ = ["LV_INPUTS", "LV_QOIS", "MODEL_A", "ForwardResult", "LVForwardMap", "best_start", "check_lv_mesh", "material_inputs",
           "model_a_means"]

log = logging.getLogger(__name__)

#: Model A of the original study (Osnes & Sundnes 2012): name -> (distribution, mean, std,
#: unit). LogNormal mean and std are those of the variable itself.
MODEL_A: dict[str, tuple[str, float, float, str]] = {
    "bff": ("normal", 6.6, 0.99, "-"),
    "bxx": ("normal", 4.0, 0.6, "-"),
    "bfx": ("normal", 2.6, 0.39, "-"),
    "K": ("lognormal", 10.0, 1.5, "kPa"),
    "C": ("lognormal", 1.1, 0.165, "kPa"),
    "alpha_endo": ("normal", DEFAULT_ANGLES["alpha_endo"], 7.5, "degree"),
    "alpha_epi": ("normal", DEFAULT_ANGLES["alpha_epi"], 6.0, "degree"),
    "beta_endo": ("normal", DEFAULT_ANGLES["beta_endo"], 9.75, "degree"),
    "beta_epi": ("normal", DEFAULT_ANGLES["beta_epi"], 3.75, "degree"),
}
LV_INPUTS: tuple[str, ...] = tuple(MODEL_A)
LV_QOIS: tuple[str, ...] = QOI_NAMES  # in column order
MATERIAL_INPUTS = ("C", "K", "bff", "bxx", "bfx")
ANGLE_INPUTS = ("alpha_endo", "alpha_epi", "beta_endo", "beta_epi")


def model_a_means() -> dict[str, float]:
    """The Model A means as a parameter mapping."""
    return {k: v[1] for k, v in MODEL_A.items()}


def material_inputs(law: str) -> dict[str, float]:
    """The parameters of a material law, name -> default (its cited preset; Guccione: the Model A means).

    >>> material_inputs("neo-hookean")
    {'mu': 15.0, 'K': 100.0}
    """
    from lvuq.mechanics.laws import law_defaults

    return law_defaults(law)


@dataclass
class ForwardResult:
    """Outcome of one forward solve.

    Attributes
    ----------
    qoi : the map's QoIs of the loaded state, in its order (``LVForwardMap.qoi_names``): floats,
        ``pv_volume`` an (N,) array (NaN when not converged)
    converged : whether full pressure was reached (and the user QoI function succeeded)
    reason : why not (empty when converged)
    newton_iterations : all Newton updates of the solve
    wall_time : seconds, fibers + solve + QoIs
    displacement : (n_dofs,) solution (the last converged state if not converged), in the
        canonical frame of the map (``LVForwardMap.frame``), cm
    reference_qoi : the QoIs of the unloaded mesh (the four of the original study and the selected ones that have one)
    solution : the :class:`~lvuq.mechanics.solution.Solution` (steps, timings)
    pv_pressure : (N,) the pressures of ``qoi["pv_volume"]``, kPa (empty without ``pv_points``)
    pv_states : (N, n_dofs) the converged states at those pressures (a warm start ``initial_guess``
        of a neighbouring sample's pressure-volume solve), None without ``pv_points``
    """

    qoi: dict[str, float]
    converged: bool
    reason: str
    newton_iterations: int
    wall_time: float
    displacement: np.ndarray
    reference_qoi: dict[str, float] = field(default_factory=dict)
    solution: object = None
    pv_pressure: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pv_states: np.ndarray | None = None


class LVForwardMap:
    """Parameters -> QoIs of the LV passive-inflation problem on one mesh.

    Parameters
    ----------
    mesh
        Path of an LV mesh (facets BASE, ENDO, EPI) or a :class:`~lvuq.fem.mesh.Mesh`,
        in any orientation and position.
    element
        ``"P1"`` (the reference model) or ``"P2"``.
    pressure
        End-diastolic cavity pressure, kPa (the original study: 2).
    base_spring
        Robin stiffness on the base, kPa/cm (the original study: 1).
    load_steps
        Initial number of pressure increments of a cold solve.
    linear_solver
        Name of the linear solver (see :mod:`lvuq.mechanics.linsolve`); default
        ``"auto"``: :func:`~lvuq.mechanics.linsolve.choose_linear_solver` for the
        element and size, measured by ``benchmarks/bench_linear_solvers.py``
        (``pardiso-sym`` with MKL, else ``lu-reuse``). One solver object serves all
        samples, so its AMG hierarchy or factorisation is reused.
    units
        Length unit of the mesh: "cm" (default), "mm" or "m". Pressures stay
        kPa, the base spring kPa/cm, the QoIs cm and cm^3.
    groups
        LV group name -> the mesh's group name or gmsh physical tag, e.g.
        ``{"ENDO": "endocardium", "BASE": 6}`` (:func:`lvuq.fem.groups.map_groups`).
    follower
        True (as in the original study): the cavity pressure follows the current surface;
        False: a dead load on the reference surface.
    qois
        QoI names, in order: from :data:`lvuq.lv.catalogue.CATALOGUE`, or (with
        ``qoi_function``) from the user function; default the four of the original study
        (:data:`LV_QOIS`) and all of the user function's.
    pv_points
        N >= 1: also the pressure-volume curve ``pv_volume`` (N,), the cavity
        volume at the pressures ``k pressure / N``, k = 1..N
        (:attr:`pv_pressures`), which the load stepping lands on. A warm start
        (one state) cannot give the curve: with ``pv_points`` a solve from
        ``initial_guess`` of shape (n_dofs,) steps from zero like a cold one;
        one of shape (N, n_dofs) (a neighbour's ``ForwardResult.pv_states``) is
        a warm start at every pressure (:func:`lvuq.mechanics.solution.solve`).
    qoi_function, qoi_dirs
        A user QoI function, a callable or ``"module:callable"``
        (:mod:`lvuq.lv.userqoi`), and the folders searched first for its module.
    material
        The material law (:data:`lvuq.mechanics.laws.LAWS`); :meth:`solve` takes
        its parameters (:func:`material_inputs`) and the four LDRB angles.

    Raises
    ------
    MeshError
        At construction, one line naming the file: mesh missing or not a
        mesh, LV groups missing and not derivable, fibers not computable.
    """

    def __init__(self, mesh, element: str = "P1", pressure: float = 2.0, base_spring: float = 1.0,
                 load_steps: int = 4, linear_solver: str | None = None, units: str = "cm",
                 groups: Mapping[str, str | int] | None = None, follower: bool = True,
                 qois=None, pv_points: int = 0, qoi_function=None, qoi_dirs=(), material: str = "guccione"):
        from lvuq.fem.assembly import Space
        from lvuq.lv.frame import load_lv_mesh
        from lvuq.lv.outputs import LVOutputs
        from lvuq.lv.qoi import LVGeometry
        from lvuq.mechanics.laws import law_class
        from lvuq.mechanics.linsolve import make_linear_solver

        self.law = law_class(material, "LV model: material")
        #: the inputs of :meth:`solve`: the law's parameters, then the LDRB angles
        self.inputs: tuple[str, ...] = self.law.parameter_names() + ANGLE_INPUTS

        if element not in ELEMENTS:
            raise InputError(f"LV model: element = {element!r}: {did_you_mean(element, ELEMENTS)}")
        if not pressure >= 0:
            raise InputError(f"LV model: pressure must be >= 0 kPa, got {pressure!r}")
        if not base_spring >= 0:
            raise InputError(f"LV model: base_spring must be >= 0 kPa/cm, got {base_spring!r}")
        self.lv_mesh = load_lv_mesh(mesh, units, groups)
        self.mesh, self.frame = self.lv_mesh.mesh, self.lv_mesh.frame
        self.geometry = LVGeometry.from_mesh(self.mesh)
        self._axes = _ldrb_axes(self.mesh)
        self.element, self.pressure, self.base_spring = element, float(pressure), float(base_spring)
        self.load_steps, self.follower = int(load_steps), bool(follower)
        self.space = Space(self.mesh, element)
        self.linear_solver = make_linear_solver(linear_solver or "auto", element=element, n_dofs=self.space.n_dofs)
        self._linear_solver_name = linear_solver or "auto"
        self._p1 = None  # (space, linear solver) of the P1 start of cold P2 solves, built on first use
        self.outputs = LVOutputs(self.mesh, self.geometry, self.space.dx, self._axes.phi, self.pressure, qois,
                                 pv_points, qoi_function, qoi_dirs, self.fibers(model_a_means()), model_a_means())
        self.reference_qoi = self.outputs.reference

    @property
    def qoi_names(self) -> tuple[str, ...]:
        """The QoIs of :meth:`solve`, in order."""
        return self.outputs.names

    @property
    def pv_pressures(self) -> np.ndarray:
        """(N,) pressures of the pressure-volume curve, kPa (empty without ``pv_points``)."""
        return self.outputs.pv_pressures

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    @property
    def n_dofs(self) -> int:
        return self.space.n_dofs

    def mesh_displacement(self, u: np.ndarray) -> np.ndarray:
        """Vertex displacements (n_vertices, 3) of a solution ``u`` in the mesh file's frame and units."""
        return self.frame.vectors_to_mesh(self.space.vertex_values(u))

    # ---------------------------------------------------------------- fibers
    def fibers(self, params: Mapping[str, float], fiber_angle: np.ndarray | None = None):
        """The fiber field of a sample: LDRB with its angles, rotated by ``fiber_angle`` (rad, per vertex).

        The two LDRB Laplace problems do not depend on the angles: they are
        solved once per forward map and only the rotations are redone.
        """
        from lvuq.fibers.ldrb import with_angles
        from lvuq.fibers.perturbation import rotate_frame

        field_ = with_angles(self._axes, *(float(params[k]) for k in ANGLE_INPUTS))
        if fiber_angle is not None:
            angle = np.asarray(fiber_angle, dtype=float)
            if angle.shape != (self.n_vertices,):
                raise InputError(f"LV model: fiber_angle has shape {angle.shape}; expected ({self.n_vertices},)")
            field_ = rotate_frame(field_, angle)
        return field_

    def problem(self, params: Mapping[str, float], fiber_angle: np.ndarray | None = None, space=None):
        """The :class:`~lvuq.mechanics.problem.MechanicsProblem` of one sample (on ``space``, default the map's)."""
        from lvuq.mechanics.problem import Dirichlet, MechanicsProblem, Pressure, Robin

        missing = [k for k in self.inputs if k not in params]
        if missing:
            raise InputError(f"LV model: missing inputs {', '.join(missing)}; the {len(self.inputs)} are "
                             f"{', '.join(self.inputs)}")
        unknown = [k for k in params if k not in self.inputs]
        if unknown:
            raise InputError(f"LV model: unknown inputs {', '.join(unknown)}; the {len(self.inputs)} are "
                             f"{', '.join(self.inputs)}")
        material = self.law(**{k: float(params[k]) for k in self.law.parameter_names()})
        fib = self.fibers(params, fiber_angle)
        # canonical frame: z is the base-plane normal, the long axis
        bcs = [Pressure("ENDO", self.pressure, follower=self.follower), Robin("BASE", self.base_spring), Dirichlet("BASE", (2,))]
        space = space or self.space
        return MechanicsProblem(self.mesh, material, (fib.f, fib.s, fib.n), space.element.name, bcs, space=space)

    # ----------------------------------------------------------------- solve
    def move_to(self, points: np.ndarray | None) -> None:
        """Move the reference vertices to ``points`` (n_vertices, 3), in the mesh file's frame and units.

        Same cells and groups; the geometry (frame, gradients, facet normals,
        LDRB fibers, reference QoIs) follows, the pattern, solver analysis and
        kernels are kept (:mod:`lvuq.lv.moving`). ``None``: the mesh's own
        vertices. Raises :class:`~lvuq.errors.MeshError` for positions with no
        valid LV (the map stays at the mesh's own vertices).
        """
        from lvuq.lv.moving import GeometryMover

        if self._mover is None:
            if points is None:
                return
            self._mover = GeometryMover(self)
        self._mover.move(points)

    _mover = None

    def solve(self, params: Mapping[str, float], fiber_angle: np.ndarray | None = None,
              initial_guess: np.ndarray | Sequence[np.ndarray] | None = None, careful: bool = False,
              points: np.ndarray | None = None) -> ForwardResult:
        """Solve one sample; never raises for non-convergence (``converged=False``, ``reason``).

        ``points``: the sample's reference vertices (:meth:`move_to`); a
        sample whose points give no valid LV fails with the reason.

        ``initial_guess`` may be a list of candidate starts: Newton starts from
        the one with the smallest out-of-balance force at full load
        (:func:`best_start`; one residual each, the chosen one's also Newton's first).

        A P2 solve without ``initial_guess`` starts from the P1 solution of the
        same sample (load stepping on the P1 space with P2's quadrature rule,
        :meth:`_p1_space`; its nodal displacement interpolated to the P2 nodes,
        then Newton at full load on P2, damped if full steps fail,
        :func:`~lvuq.mechanics.solution.solve`; load stepping on P2 if that
        fails too): P1 costs a few percent of P2 and leaves P2 a handful of
        Newton updates at one load level (``warm_start`` ``"P1"``, or ``"P1
        damped"`` for the damped attempt, as Holzapfel-Ogden takes).
        """
        from lvuq.lv.userqoi import UserQoIError
        from lvuq.mechanics.solution import solve

        t0 = time.perf_counter()
        try:
            self.move_to(points)
        except MeshError as exc:
            return ForwardResult(self.outputs.nan(), False, str(exc), 0, time.perf_counter() - t0,
                                 np.zeros(self.n_dofs), {k: float("nan") for k in self.reference_qoi})
        out = self.outputs
        problem = self.problem(params, fiber_angle)
        if isinstance(initial_guess, (list, tuple)):  # candidates: one alone is used as it is
            initial_guess = initial_guess[0] if len(initial_guess) == 1 else best_start(problem, initial_guess)
        initial_guess, path = self._warm_start(initial_guess, problem.n_dofs)
        from_p1 = initial_guess is None and path is None and self.element == "P2"
        if from_p1:
            initial_guess, path = self._p1_start(params, fiber_angle, careful)
            from_p1 = initial_guess is not None or path is not None
        sol = solve(problem, u0=initial_guess, load_steps=self.load_steps, careful=careful,
                    linear_solver=self.linear_solver, stops=out.stops, path=path)
        if from_p1:
            sol.warm_start = {"used": "P1", "path": "P1", "damped": "P1 damped"}.get(sol.warm_start, "P1 failed")
        states = np.array(sol.stop_states) if out.stops and sol.converged else None
        reason = sol.reason
        if sol.converged:
            try:
                fibers = None if out.user is None else self.fibers(params, fiber_angle)
                qoi = out.evaluate(problem, sol.u, sol.stop_states, fibers, params)
            except UserQoIError as exc:
                qoi, reason = out.nan(), str(exc)
            else:
                if all(np.all(np.isfinite(v)) for v in qoi.values()):
                    return ForwardResult(qoi, True, "", sol.total_iterations, time.perf_counter() - t0, sol.u,
                                         self.reference_qoi, sol, out.pv_pressures, states)
                reason = "non-finite QoIs"
        return ForwardResult(out.nan(), False, reason, sol.total_iterations, time.perf_counter() - t0, sol.u,
                             self.reference_qoi, sol, out.pv_pressures, states)

    def sensitivities(self, params: Mapping[str, float], u: np.ndarray, names: Sequence[str],
                      fiber_angle: np.ndarray | None = None, rel_step: float = 1e-4,
                      fiber_directions: Mapping[str, np.ndarray] | None = None,
                      shape: tuple[Mapping[str, float], Callable[[Mapping[str, float]], np.ndarray]] | None = None,
                      ) -> np.ndarray:
        """Derivatives du/dp (n_dofs, len(names)) of the solution ``u`` of ``params`` with respect to the
        parameters ``names``: ``-A^{-1} dR/dp_j`` with the tangent ``A`` at ``u`` (the map's linear solver)
        and the residual's derivative by a central difference of step ``rel_step * max(|p_j|, 1)``.

        A name of ``fiber_directions`` is instead a coordinate of the fiber-angle
        field: its column is the derivative along that field (n_vertices,) rad,
        ``fiber_angle + t * direction`` at ``t = 0`` (central difference of step
        ``rel_step``) - e.g. a Karhunen-Loeve coefficient of a random fiber field,
        whose direction is its mode times the square root of its eigenvalue.

        A name of ``shape = (values, points)`` is a coordinate of the reference
        geometry: ``u`` solves the map at the vertices ``points(values)`` (file
        frame, :meth:`move_to`), and the residual's difference moves the vertices
        to ``points(values with that coordinate +- its step)`` at the same
        displacement dofs (frame, fibers, facets and QoI data follow the move).
        The map is at ``points(values)`` on return.

        ``u + S (p' - p)`` is the first-order prediction of the solution at
        ``p'`` (a sweep's warm starts, :mod:`lvuq.models.warmstarts`).
        """
        directions = dict(fiber_directions or {})
        shape_values, points_of = (dict(shape[0]), shape[1]) if shape is not None else ({}, None)
        if shape_values:
            self.move_to(points_of(shape_values))
        pb = self.problem(params, fiber_angle)
        w = pb.to_basis(pb.apply_dirichlet(np.asarray(u, dtype=float), 1.0))
        A = pb.jacobian(pb.from_basis(w), 1.0, pb.free)
        base = pb.from_basis(w)
        angle0 = np.zeros(self.n_vertices) if fiber_angle is None else np.asarray(fiber_angle, dtype=float)

        def residual(name: str, value: float) -> np.ndarray:
            if name in shape_values:
                self.move_to(points_of(dict(shape_values, **{name: value})))
                return self.problem(params, fiber_angle).basis_residual(w, 1.0)[0][pb.free]
            if name in directions:
                return self.problem(params, angle0 + value * np.asarray(directions[name], dtype=float)
                                    ).basis_residual(w, 1.0)[0][pb.free]
            return self.problem(dict(params, **{name: value}), fiber_angle).basis_residual(w, 1.0)[0][pb.free]

        dr = []
        try:
            for name in names:
                if name in directions:
                    p, h = 0.0, rel_step
                else:
                    p = float(shape_values[name] if name in shape_values else params[name])
                    h = rel_step * max(abs(p), 1.0)
                dr.append((residual(name, p + h) - residual(name, p - h)) / (2.0 * h))
        finally:
            if shape_values:
                self.move_to(points_of(shape_values))
        self.linear_solver.bind(pb)
        out = np.zeros((pb.n_dofs, len(names)))
        for j, d in enumerate(dr):
            dw = self.linear_solver.solve(A, -d, 1e-8)
            wj = w.copy()
            wj[pb.free] += dw
            out[:, j] = pb.from_basis(wj) - base
        return out

    def _warm_start(self, guess, n_dofs: int):
        """(u0, path) for :func:`~lvuq.mechanics.solution.solve` from an ``initial_guess`` (None: none)."""
        if guess is None:
            return None, None
        shape = np.shape(guess)
        if self.outputs.stops and shape == (len(self.outputs.stops), n_dofs):
            return None, np.asarray(guess, dtype=float)
        if shape == (n_dofs,) and not self.outputs.stops:
            return guess, None
        return None, None

    def _p1_start(self, params, fiber_angle, careful: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The P1 solution of a sample interpolated to the P2 nodes (vertices, then edge midpoints): (u0, None),
        or with a pressure-volume curve (None, its P1 states at the curve's pressures); (None, None) if P1 fails."""
        from lvuq.mechanics.solution import solve

        if self._p1 is None:
            self._p1 = self._p1_space()
        space, linear_solver = self._p1
        stops = self.outputs.stops
        # only a start for P2, which differs from P1 by a few percent: no need for the full Newton tolerance
        sol = solve(self.problem(params, fiber_angle, space=space), load_steps=self.load_steps, careful=careful,
                    linear_solver=linear_solver, rtol=1e-6, inc_tol=1e-3, stops=stops)
        if not sol.converged:
            log.debug("P1 start of a P2 solve failed (%s); P2 from zero", sol.reason)
            return None, None
        edges = self.space.edges

        def to_p2(u):
            U = u.reshape(-1, 3)
            return np.vstack([U, 0.5 * (U[edges[:, 0]] + U[edges[:, 1]])]).ravel()

        if stops:
            return None, np.array([to_p2(u) for u in sol.stop_states])
        return to_p2(sol.u), None

    def _p1_space(self):
        """(space, linear solver) of the P1 start: P1 with the P2 space's quadrature rule.

        With P1's one point per cell the P1 state balances the fiber frame at
        the cell centres only; near the apex, where the LDRB frame turns fast,
        it then stretches the fibers at P2's quadrature points far more than
        P2's solution does (Holzapfel-Ogden, lv-medium: I4f up to 1.76 against
        1.23, a start at 2.6e3 times the reference residual). On P2's points
        the start has I4f at most 1.29 and the P1 solve itself needs fewer
        Newton updates (25 against 27 there; lv-coarse 26 against 36).
        """
        from lvuq.fem.assembly import Space
        from lvuq.mechanics.linsolve import make_linear_solver

        space = Space(self.mesh, "P1", self.space.rule.degree)
        return space, make_linear_solver(self._linear_solver_name, element="P1", n_dofs=space.n_dofs)

    def __call__(self, params: Mapping[str, float], **kwargs) -> dict[str, float]:
        """QoIs of a sample (raises :class:`~lvuq.errors.ConvergenceError` if it fails)."""
        from lvuq.errors import ConvergenceError

        res = self.solve(params, **kwargs)
        if not res.converged:
            raise ConvergenceError(f"LV solve failed: {res.reason}", res.solution)
        return res.qoi


def best_start(problem, starts: Sequence[np.ndarray]) -> np.ndarray | None:
    """Of candidate starts (n_dofs,) of a problem, the one whose out-of-balance force at full load
    (free dofs, Dirichlet values applied) is smallest; None when none is usable (wrong size, not finite)."""
    best, best_norm, kept = None, np.inf, None
    for u in starts:
        if u is None or np.shape(u) != (problem.n_dofs,):
            continue
        w = problem.to_basis(problem.apply_dirichlet(np.asarray(u, dtype=float), 1.0))
        with np.errstate(all="ignore"):
            out = problem.basis_residual(w, 1.0)
            norm = float(np.linalg.norm(out[0][problem.free]))
        if norm < best_norm:  # NaN never is
            best, best_norm, kept = u, norm, (w, out)
    if kept is not None and hasattr(problem, "keep_residual"):  # Newton's first residual, from the same start
        problem.keep_residual(kept[0], 1.0, kept[1])
    return best


def _ldrb_axes(mesh):
    """The LDRB Laplace solutions and axes of an LV mesh; a one-line MeshError if they fail."""
    from lvuq.fibers.ldrb import ldrb

    try:
        axes = ldrb(mesh)
    except MeshError:
        raise
    except (ArithmeticError, RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        raise MeshError(f"{mesh.source}: cannot compute LDRB fibers: {exc}".splitlines()[0]) from exc
    bad = ~np.all(np.isfinite(np.hstack([axes.f, axes.s, axes.n])), axis=1)
    if bad.any():
        raise MeshError(f"{mesh.source}: cannot compute LDRB fibers: not finite at {int(bad.sum())} vertices "
                        f"(first: vertex {int(np.flatnonzero(bad)[0])})")
    return axes


def check_lv_mesh(mesh, units: str = "cm", groups: Mapping[str, str | int] | None = None,
                  where: str = "groups") -> dict:
    """Pre-flight check of an LV mesh, cheap next to one solve: read, map, derive, frame, LDRB once.

    Parameters
    ----------
    mesh, units, groups
        As for :class:`LVForwardMap`.
    where
        How ``groups`` is called in messages, e.g. ``"[model.groups]"``.

    Returns
    -------
    dict with ``mesh``, ``units``, ``n_vertices``, ``n_cells``, ``groups``
    (the mapping applied), ``derived_groups``, ``base_normal`` (the long axis
    in the file's directions) and ``reference_qoi`` (cm^3, cm).

    Raises
    ------
    MeshError
        One line naming the file and what is wrong (see :class:`LVForwardMap`).
    """
    from lvuq.lv.frame import load_lv_mesh
    from lvuq.lv.qoi import LVGeometry, lv_qois

    lv = load_lv_mesh(mesh, units, groups, where)
    geometry = LVGeometry.from_mesh(lv.mesh)
    _ldrb_axes(lv.mesh)
    return {**lv.summary(), "reference_qoi": lv_qois(geometry, lv.mesh.points)}

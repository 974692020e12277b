"""Moving the reference vertices of an LV forward map: per-sample geometry on one topology.

A shape study (:mod:`lvuq.lv.ellipsoid`, :mod:`lvuq.lv.shapemodes`) solves
the LV on the same cells with other vertex positions, sample after sample.
:class:`GeometryMover` moves an :class:`~lvuq.lv.model.LVForwardMap` to new
positions and keeps what depends on the topology only:

kept (topology)
    the vertex numbering, cells and groups (:class:`~lvuq.lv.qoi.LVGeometry`,
    the outward BASE triangles), the sparsity :class:`~lvuq.fem.assembly.Pattern`
    with its free-dof blocks and the compiled kernels' cell positions, the
    linear solver (PARDISO's analysis of that pattern, and its current
    factors as the first preconditioner of the next sample), the LDRB
    Laplace blocks' orderings and factors (:class:`~lvuq.fibers.ldrbmoving.MovingLDRB`),
    the warm starts of the sweep layer (the same dofs).
recomputed (geometry)
    the canonical frame (base plane and long axis of the new positions, so
    a tilted or shifted base keeps the long-axis clamp along its normal),
    shape-function gradients and integration weights, the boundary facets'
    normals and areas, the LDRB fibers, the QoIs' geometric data (cell
    volumes, wall thirds, mid-wall curves: :meth:`lvuq.lv.outputs.LVOutputs.moved`)
    and the reference (unloaded) QoIs.

The positions are given in the mesh file's frame and units, as the file's
vertices; the template's own positions restore the map's construction state
exactly (the same arrays, so a sample at the template shape is the fixed-mesh
solve bit for bit).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from lvuq.errors import InputError, MeshError
from lvuq.fem.mesh import orient_facets

__all__ = ["GeometryMover", "PlacedGeometry"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class PlacedGeometry:
    """The geometry-dependent state of a forward map at one set of reference positions."""

    lv_mesh: object      # lvuq.lv.frame.LVMesh (canonical mesh, frame)
    space: object        # lvuq.fem.assembly.Space
    p1_space: object     # the P1 space of a P2 map's P1 start, or None
    axes: object         # LDRB axes (lvuq.fibers.fields.FiberField)
    outputs: object      # lvuq.lv.outputs.LVOutputs: the QoIs' geometric data and the reference values


class GeometryMover:
    """Moves one :class:`~lvuq.lv.model.LVForwardMap` between vertex positions of its mesh's topology.

    Parameters
    ----------
    fm
        The forward map, as built (its state is the template's).

    Attributes
    ----------
    fresh_factors : bool
        False (default): the linear solver keeps preconditioning with the
        previous geometry's factors and refactors by its own rule (GMRES
        iterations and time against a factorisation); True: new factors at
        the first system after a move (:meth:`~lvuq.mechanics.linsolve.LinearSolver.stale`;
        the symbolic analysis is kept). Measured (``benchmarks/bench_shape.py
        --both-policies``, lv-medium P1, 13 warm samples, two runs): CPU per
        sample 0.52 s kept against 0.75 s fresh (median; 1.2 against 2.2
        factorisations per sample), 0.63 against 0.69 s in the other run.
    """

    fresh_factors = False

    def __init__(self, fm):
        self.fm = fm
        if fm.element == "P2" and fm._p1 is None:  # the P1 start of P2 solves moves with the mesh: build it now
            fm._p1 = fm._p1_space()
        self.template = self._state()
        mesh = fm.mesh
        self.n_vertices = mesh.n_vertices
        self.base = orient_facets({"BASE": mesh.facet_group("BASE")}, mesh.cells, mesh.n_vertices,
                                  mesh.source)["BASE"]
        self._ldrb = None  # MovingLDRB, built on the first moved sample
        self._current: np.ndarray | None = None  # canonical positions of the current state (None: the template)

    def _state(self) -> PlacedGeometry:
        fm = self.fm
        p1 = fm._p1[0] if fm._p1 is not None else None
        return PlacedGeometry(fm.lv_mesh, fm.space, p1, fm._axes, fm.outputs)

    def _install(self, state: PlacedGeometry) -> None:
        fm = self.fm
        fm.lv_mesh, fm.mesh, fm.frame = state.lv_mesh, state.lv_mesh.mesh, state.lv_mesh.frame
        fm.space, fm._axes, fm.outputs = state.space, state.axes, state.outputs
        fm.reference_qoi = state.outputs.reference
        if state.p1_space is not None and fm._p1 is not None:
            fm._p1 = (state.p1_space, fm._p1[1])
        if self.fresh_factors:  # fresh factors for the new geometry (the symbolic analysis is kept)
            fm.linear_solver.stale()
            if fm._p1 is not None:
                fm._p1[1].stale()

    def canonical(self, points: np.ndarray) -> tuple[np.ndarray, object]:
        """Positions in the file's frame and units (n_vertices, 3) -> (canonical positions in cm, their frame)."""
        from lvuq.lv.frame import lv_frame

        x = np.asarray(points, dtype=float)
        if x.shape != (self.n_vertices, 3):
            raise InputError(f"LV model: points have shape {x.shape}; the mesh has ({self.n_vertices}, 3)")
        if not np.all(np.isfinite(x)):
            raise MeshError(f"{self.fm.mesh.source}: moved vertices: {int((~np.isfinite(x)).any(axis=1).sum())} "
                            f"positions are not finite")
        scale = self.template.lv_mesh.frame.scale
        scaled = x * scale
        tmesh = self.template.lv_mesh.mesh
        frame = lv_frame(replace(tmesh, points=scaled), scale, base=self.base)
        return (scaled - frame.origin) @ frame.rotation.T, frame

    def move(self, points: np.ndarray | None) -> None:
        """Put the map at ``points`` (file frame and units; None: the mesh's own).

        Raises :class:`~lvuq.errors.MeshError` (one line) when the positions
        give no valid LV: inverted cells, a base normal towards the apex,
        LDRB fibers not computable. The map is then back at the template.
        """
        if points is None:
            if self._current is not None:
                self._install(self.template)
                self._current = None
            return
        canonical, frame = self.canonical(points)
        if np.array_equal(canonical, self.template.lv_mesh.mesh.points):
            self.move(None)
            return
        if self._current is not None and np.array_equal(canonical, self._current):
            return
        try:
            state = self._placed(canonical, frame)
        except MeshError:
            self.move(None)
            raise
        self._install(state)
        self._current = canonical

    def _placed(self, canonical: np.ndarray, frame) -> PlacedGeometry:
        from lvuq.fem.assembly import cell_inverses
        from lvuq.fibers.ldrbmoving import MovingLDRB

        t = self.template
        tmesh = t.lv_mesh.mesh
        mesh = replace(tmesh, points=canonical)
        inverses = cell_inverses(canonical, np.asarray(tmesh.cells))  # of the affine cells: P1, P2 and LDRB alike
        space = t.space.moved(mesh, inverses)
        p1 = t.p1_space.moved(mesh, inverses) if t.p1_space is not None else None
        if self._ldrb is None:
            self._ldrb = MovingLDRB(tmesh)
        try:
            axes = self._ldrb.axes(canonical, inverses=inverses)
        except (ArithmeticError, RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
            reason = f"{tmesh.source}: moved vertices: cannot compute LDRB fibers: {exc}".splitlines()[0]
            raise MeshError(reason) from exc
        bad = ~np.all(np.isfinite(np.hstack([axes.f, axes.s, axes.n])), axis=1)
        if bad.any():
            raise MeshError(f"{tmesh.source}: moved vertices: LDRB fibers not finite at {int(bad.sum())} vertices")
        outputs = t.outputs.moved(mesh, space.dx, axes.phi)
        return PlacedGeometry(replace(t.lv_mesh, mesh=mesh, frame=frame), space, p1, axes, outputs)

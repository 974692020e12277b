"""The LV finite-element model as a study's model kind (``[study] model = "lv"``).

Each worker process builds one :class:`lvuq.lv.model.LVForwardMap` per mesh,
options and thread (mesh, FE space, LDRB Laplace solves, compiled kernels,
linear-solver set-up) and reuses it for every sample. Inputs listed neither
in ``[inputs]`` nor in ``[fixed]`` are held at their Model A means.

Material (``[model] material``, default ``"guccione"``): any law of
:data:`lvuq.mechanics.laws.LAWS`. The inputs are that law's parameters by
name (defaults :func:`lvuq.lv.model.material_inputs`: the Model A means for
Guccione, Holzapfel & Ogden 2009 for ``holzapfel-ogden``), each > 0, and the
four LDRB angles (Model A means).

Warm starts (``[model] warm_start``, default true): each solve starts from a
first-order prediction of its displacement - the nominal solution, or the
worker's nearest earlier one, moved by the derivatives of the nominal
solution with respect to the inputs, whichever has the smaller residual
(:class:`lvuq.models.warmstarts.WarmStarts`; the warm-up computes the
derivatives) - and the runner hands a worker its samples in a
nearest-neighbour order (``near_first``). Measured (``benchmarks/bench_runner.py --lv``):
3x less time per solve on lv-medium, 2.5x on lv-coarse than cold solves from
the nearest solution alone, and 3.5 instead of 4.7 Newton updates per sample
with the prediction (``benchmarks/bench_latency.py``); QoIs differ from cold
solves by < 1e-10 relative (the Newton tolerance), so results of resumed runs
equal uninterrupted ones to that level, not bit for bit (``warm_start = false``
gives bitwise reproducibility).

QoIs (``[model] qois``, default the four of the original study): names of the LV QoI
catalogue (:data:`lvuq.lv.catalogue.CATALOGUE`: strains, stresses, twist,
...) and, with ``qoi_function = "module:callable"`` (:mod:`lvuq.lv.userqoi`;
the module searched first in the study file's folder), the names that
function returns, which ``qois`` must then list. ``pv_points = N`` adds the
vector QoI ``pv_volume`` (N columns ``pv_volume[k]``: the cavity volume at
the pressures (k + 1) pressure / N). With a curve the warm starts are the
neighbours' states at its pressures (a single state cannot give the curve).

Geometry inputs (``[model] geometry = "ellipsoid"``, ``[model.shape] modes``):
:mod:`lvuq.models.lvgeometry`; each sample's vertices move on the template's
topology and its reference QoIs are stored as the ``*_ref`` columns.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from lvuq.errors import InputError, did_you_mean
from lvuq.fem.elements import ELEMENTS
from lvuq.mechanics.laws import DEFAULT_LAW, LAWS, law_class
from lvuq.models import lvgeometry
from lvuq.models.base import _QOI_NAME, Evaluation, ModelKind, QoI, Row, thread_slot, to_columns
from lvuq.tomlcheck import MISSING, Checker, Key, declare

__all__ = ["LVKind", "LV_MAP_OPTIONS", "UNITS", "WARM_START_DEFAULT", "lv_map_kwargs"]

log = logging.getLogger(__name__)

#: Length units of a mesh (``[model] units``); lvuq works in cm.
UNITS = ("cm", "mm", "m")
LV_GROUPS = ("BASE", "ENDO", "EPI", "ENDORING", "EPIRING", "ENDOPT", "EPIPT", "MYOCARDIUM")
GROUP_KEYS = declare("study", "model.groups", [
    Key(g, "any", f"the mesh's group name (string) or gmsh physical tag (integer) of {g}") for g in LV_GROUPS],
    applies="lv")
WARM_START_DEFAULT = True
#: ``[model]`` options passed on to :class:`lvuq.lv.model.LVForwardMap` when given.
LV_MAP_OPTIONS = ("units", "groups", "follower", "qois", "pv_points", "qoi_function", "material")


def lv_map_kwargs(opts: Mapping) -> dict:
    """Keyword arguments of :class:`lvuq.lv.model.LVForwardMap` for a study's ``[model]`` options."""
    kw = {"element": opts["element"], "pressure": float(opts["pressure"]),
          "base_spring": float(opts["base_spring"])}
    kw.update({k: opts[k] for k in LV_MAP_OPTIONS if k in opts})
    if "study_dir" in opts:
        kw["qoi_dirs"] = [opts["study_dir"]]
    return kw


class LVKind(ModelKind):
    """The LV passive-inflation model (a material law, LDRB fibers, Newton)."""

    name = "lv"
    description = ("lvuq's finite-element LV model: material parameters and fiber angles -> cavity "
                   "volume, apex lengthening, ...")
    careful_retry = True
    random_field = True
    near_first = True
    keys = (
        Key("mesh", "path", "LV mesh file (gmsh .msh or any meshio format), relative to the study file", MISSING),
        Key("element", "string", "finite element of the displacement", "P1", choices=ELEMENTS),
        Key("pressure", "number", "end-diastolic cavity pressure", 2.0, "kPa"),
        Key("base_spring", "number", "Robin spring stiffness on the base", 1.0, "kPa/cm"),
        Key("warm_start", "boolean", "start each solve from the worker's nearest earlier solution", True),
        Key("follower", "boolean", "the cavity pressure follows the deformed surface (false: dead load)", True),
        Key("units", "string", "length unit of the mesh file", "cm", choices=UNITS),
        Key("groups", "table", "LV group name -> the mesh's group name or gmsh physical tag "
            f"(keys: {', '.join(LV_GROUPS)})"),
        Key("qois", "list", "the QoIs, in store column order: names of the LV QoI catalogue (cavity_volume, "
            "fiber_strain_endo, gls, twist, ...) and, with qoi_function, of that function",
            ["cavity_volume", "apex_lengthening", "wall_thickness", "wall_volume"]),
        Key("pv_points", "integer", "N >= 1: also the pressure-volume curve pv_volume (N values), the cavity "
            "volume at the pressures k pressure / N, k = 1..N"),
        Key("qoi_function", "string", "your QoI function 'module:callable' of the solved state (module searched "
            "first in the study file's folder); list its QoIs in qois"),
        Key("material", "string", "the material law; its parameters are inputs by name", DEFAULT_LAW,
            choices=tuple(LAWS)),
        *lvgeometry.GEOMETRY_KEYS,
    )

    def options(self, ck: Checker, t: Mapping, base: Path) -> dict:
        ck.keys(t, "model", self.keys)
        geometry = lvgeometry.geometry_options(ck, t, base)
        opts: dict[str, Any] = {}
        if geometry.get("geometry") != "ellipsoid":
            mesh = t.get("mesh")
            if not isinstance(mesh, str):
                ck.fail("model.mesh", MISSING if mesh is None else mesh, "a mesh file path is required (or "
                        "geometry = 'ellipsoid')")
            mesh_path = (base / mesh).resolve()
            if not mesh_path.is_file():
                ck.fail("model.mesh", mesh, f"file {mesh_path} does not exist (paths are relative to the study file)")
            opts["mesh"] = str(mesh_path)
        opts.update({"element": ck.choice(t, "element", "model", ELEMENTS, "P1"),
                     "pressure": float(ck.number(t, "pressure", "model", 2.0, positive=True)),
                     "base_spring": float(ck.number(t, "base_spring", "model", 1.0, nonnegative=True))})
        opts.update(geometry)
        for key in ("warm_start", "follower"):
            if key in t:
                opts[key] = ck.boolean(t, key, "model")
        law = ck.choice(t, "material", "model", LAWS, DEFAULT_LAW)
        if law != DEFAULT_LAW:  # the default is not written: studies made before the key keep their hash
            opts["material"] = law
        if "units" in t:
            opts["units"] = ck.choice(t, "units", "model", UNITS)
        if "groups" in t:
            groups = ck.table(t, "groups", "model")
            ck.keys(groups, "model.groups", GROUP_KEYS)
            for k, v in groups.items():
                if isinstance(v, bool) or not isinstance(v, (str, int)):
                    ck.fail(f"model.groups.{k}", v, "must be a group name of the mesh or an integer physical tag")
            opts["groups"] = dict(groups)
        opts.update(_qoi_options(ck, t, base))
        return opts

    def inputs(self, options: Mapping) -> dict[str, Any]:
        """The law's parameters (:func:`lvuq.lv.model.material_inputs`), then the LDRB angles (Model A means)."""
        from lvuq.lv.model import ANGLE_INPUTS, material_inputs, model_a_means

        means = model_a_means()
        return {**material_inputs(options.get("material", DEFAULT_LAW)), **{k: means[k] for k in ANGLE_INPUTS},
                **lvgeometry.geometry_inputs(options)}

    def check_study(self, ck: Checker, options: Mapping, inputs, fixed: Mapping) -> None:
        """The law's parameters are > 0: fixed values and distribution means."""
        positive = law_class(options.get("material", DEFAULT_LAW)).parameter_names()
        for name, value in fixed.items():
            if name in positive and not value > 0:
                ck.fail(f"fixed.{name}", value, "must be > 0")
        for spec in inputs:
            if spec["name"] in positive and "mean" in spec and not spec["mean"] > 0:
                ck.fail(f"inputs.{spec['name']}.mean", spec["mean"], "must be > 0")
        lvgeometry.check_design(ck, options, inputs, fixed)

    def qois(self, options: Mapping) -> list[QoI]:
        from lvuq.lv.catalogue import DEFAULT_QOIS

        names = list(options.get("qois", DEFAULT_QOIS))
        n = int(options.get("pv_points", 0))
        if n and "pv_volume" not in names:
            names.append("pv_volume")
        pressures = tuple((k + 1) * float(options.get("pressure", 2.0)) / n for k in range(n)) if n else ()
        return [QoI(q, n, vector=True, axis=pressures, axis_label="cavity pressure (kPa)") if q == "pv_volume"
                else QoI(q) for q in names] + [QoI(q) for q in lvgeometry.reference_columns(options)]

    def hashed_files(self, options: Mapping) -> tuple[str, ...]:
        return tuple(k for k in ("mesh", "shape_modes") if k in options)

    def unhashed_keys(self) -> tuple[str, ...]:
        return ("study_dir",)

    def import_dirs(self, options: Mapping) -> list[str]:
        return [options["study_dir"]] if "study_dir" in options else []

    def primed_before_fork(self, task: Mapping) -> bool:
        """lvuq's own solver starts no thread; a user's QoI function (imported when the map is built) may."""
        return "qoi_function" not in task["options"]

    def prepare_key(self, task: Mapping) -> tuple:
        opts = task["options"]
        geometry = {k: opts[k] for k in ("geometry", "resolution", "layers", "shape_modes") if k in opts}
        return (opts.get("mesh"), repr(sorted(geometry.items())), repr(sorted(lv_map_kwargs(opts).items())),
                thread_slot())

    # ------------------------------------------------------------------ driver
    def preflight(self, task: Mapping) -> None:
        """Build the LV forward map once in the driver (an unrunnable study fails at once).

        Raises :class:`~lvuq.errors.InputError` (one line naming the mesh file
        and what is wrong) when the map cannot be built: mesh missing or not a
        mesh, LV groups absent and not derivable, fibers not computable. A
        build that passed is remembered on disk (``preflight`` of
        :func:`lvuq.cachedir.cache_dir`) by the mesh file's content, the model
        options and lvuq's source files, so the next study on that mesh skips
        the rebuild. A failure is never remembered.
        """
        from lvuq.cachedir import has_entry, save_text
        from lvuq.lv.model import LVForwardMap

        opts = task["options"]
        key = _preflight_key(opts) if "qoi_function" not in opts else None  # the user's module may change
        if has_entry("preflight", key):
            return
        source = opts.get("mesh", "<lv-ellipsoid>")
        try:
            LVForwardMap(lvgeometry.Geometry.build(opts).template, **lv_map_kwargs(opts))
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever stops the model is bad input for the user
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
            raise InputError(f"{source}: cannot build the LV model: {reason}") from exc
        save_text("preflight", key, f"{opts.get('mesh', '')}\n")

    # ------------------------------------------------------------------ workers
    def prepare(self, task: Mapping):
        from lvuq.lv.model import LVForwardMap
        from lvuq.models.warmstarts import WarmStarts
        from lvuq.models.workerenv import tune_malloc

        opts = task["options"]
        tune_malloc()  # undo the nanny's aggressive trimming for the solver's big buffers
        geometry = lvgeometry.Geometry.build(opts)
        log.info("building the LV forward map for %s (%s)", opts.get("mesh", "the ellipsoid"), opts["element"])
        return _LVState(LVForwardMap(geometry.template, **lv_map_kwargs(opts)), WarmStarts(), geometry)

    def evaluate(self, state: "_LVState", task: Mapping, row: Row) -> Evaluation:
        opts = task["options"]
        params = {n: float(row.values[n]) for n in task["model_inputs"] if n not in state.geometry.names}
        warm = bool(opts.get("warm_start", WARM_START_DEFAULT))
        z = list(row.coordinates)
        if (warm and state.starts.fallback is not None and tuple(task["inputs"]) not in state.starts.origins
                and not state.forward_map.outputs.stops and not state.geometry.names):
            params0 = self._nominal(state, task)  # the first sample of inputs the warm-up did not know (a random field's)
            _set_origin(state, task, params0, _nominal_key(opts, params0), row.fiber_modes)
        guess = (state.starts.guesses(z, task["inputs"]) or None) if warm else None
        t0 = time.perf_counter()
        n = len(task["qois"])
        try:
            points = state.geometry.points(row.values)
        except InputError as exc:  # a sampled shape with no valid LV: this sample fails with the reason
            return Evaluation.failed(n, str(exc), time.perf_counter() - t0)
        res = state.forward_map.solve(params, fiber_angle=row.fiber_angle, initial_guess=guess, careful=row.careful,
                                      points=points)
        wall = float(getattr(res, "wall_time", time.perf_counter() - t0))
        if not res.converged:
            return Evaluation.failed(n, str(res.reason or "not converged"), wall, int(res.newton_iterations))
        reference = {q + lvgeometry.REFERENCE_SUFFIX: v for q, v in res.reference_qoi.items()}
        y, reason = to_columns(self.qois(opts), {**res.qoi, **reference})
        if reason:
            return Evaluation.failed(n, reason, wall, int(res.newton_iterations))
        if warm:
            state.starts.add(z, _warm_state(res))
        return Evaluation(y, True, "", int(res.newton_iterations), wall)

    def _nominal(self, state: "_LVState", task: Mapping) -> dict[str, float]:
        """The nominal parameters of a task: its fixed values, else the Model A means (no geometry inputs)."""
        params = dict(self.inputs(task["options"]), **{k: float(v) for k, v in task["fixed"].items()})
        return {n: params[n] for n in task["model_inputs"] if n not in state.geometry.names}

    @staticmethod
    def _nominal_shape(state: "_LVState", task: Mapping) -> dict[str, float]:
        """The geometry inputs' nominal values: fixed, else the template's (the shipped ellipsoid, shape_k = 0)."""
        g = state.geometry
        if not g.names:
            return {}
        template = g.family.defaults() if g.family is not None else {n: 0.0 for n in g.names}
        return {n: float(task["fixed"].get(n, template[n])) for n in g.names}

    def warm_up(self, state: "_LVState", task: Mapping) -> dict:
        """Solve the nominal problem (fixed values, else Model A means): the first warm start.

        From its solution kept on disk by an earlier warm-up when there is one
        (:func:`lvuq.models.warmstarts.stored_solution`; one Newton update that
        also loads the kernels and factors), else from zero; a solution from
        zero is kept for the next worker. Then the derivatives of the nominal
        solution with respect to the study's inputs, the origin of the first-order
        warm starts (not with a pressure-volume curve, whose warm state is a path).
        """
        from lvuq.models.warmstarts import store_solution, stored_solution

        warm = bool(task["options"].get("warm_start", WARM_START_DEFAULT))
        params = self._nominal(state, task)
        shape = self._nominal_shape(state, task)
        single = not state.forward_map.outputs.stops
        key = _nominal_key(task["options"], {**params, **shape}) if single else None
        if state.primed:  # by an earlier study on this map; the derivatives of this one's inputs may be missing
            out = {"built": False}
        else:
            state.primed = True
            kept = stored_solution(key, state.forward_map.n_dofs)
            res = state.forward_map.solve(params, initial_guess=kept,
                                          points=state.geometry.points(shape) if shape else None)
            if res.converged and kept is None and single:
                store_solution(key, res.displacement)
            if res.converged and warm and state.starts.fallback is None:
                state.starts.fallback, state.nominal_shape = _warm_state(res), shape
            out = {"built": True, "converged": bool(res.converged), "from_kept_solution": kept is not None,
                   "newton_iterations": int(res.newton_iterations)}
        if warm and single and state.starts.fallback is not None and tuple(task["inputs"]) not in state.starts.origins:
            out["derivatives"] = _set_origin(state, task, params, key, None)
        return out


def _warm_state(res):
    """What a neighbour starts from: the displacement, or with a pressure-volume curve its states (N, n_dofs)."""
    return res.pv_states if res.pv_states is not None else res.displacement


def _qoi_options(ck: Checker, t: Mapping, base: Path) -> dict:
    """The checked ``qois``, ``pv_points`` and ``qoi_function`` of ``[model]`` (only those given)."""
    from lvuq.hooks import resolve_hook
    from lvuq.lv.catalogue import CATALOGUE
    from lvuq.lv.userqoi import UserQoI

    opts: dict[str, Any] = {}
    if "pv_points" in t:
        opts["pv_points"] = ck.integer(t, "pv_points", "model", minimum=1)
    if "qoi_function" in t:
        spec = ck.string(t, "qoi_function", "model", what="a function 'module:callable' is required")
        try:
            UserQoI(resolve_hook(spec, [base]))
        except (ValueError, InputError) as exc:
            ck.fail("model.qoi_function", spec, str(exc).split(": ", 1)[-1] if isinstance(exc, InputError)
                    else str(exc))
        opts.update(qoi_function=spec, study_dir=str(base))
    if "qois" not in t:
        if "qoi_function" in opts:
            ck.fail("model.qois", MISSING, "list the QoIs (the LV model's and those qoi_function returns), "
                    "e.g. qois = ['cavity_volume', 'my_qoi']")
        return opts
    names = ck.list(t, "qois", "model")
    if not names:
        ck.fail("model.qois", names, "a non-empty list of QoI names is required")
    for k, name in enumerate(names):
        at = f"model.qois[{k}]"
        if not isinstance(name, str) or not _QOI_NAME.match(name):
            ck.fail(at, name, "a QoI name of letters, digits and '_' (not starting with a digit) is required")
        if name not in CATALOGUE and "qoi_function" not in opts:
            ck.fail(at, name, did_you_mean(name, CATALOGUE))
        if name in names[:k]:
            ck.fail(at, name, f"QoI {name!r} is listed twice")
        if name == "pv_volume" and "pv_points" not in opts:
            ck.fail(at, name, "pv_volume needs pv_points = N (the number of pressures)")
    opts["qois"] = list(names)
    return opts


class _LVState:
    """A worker's forward map, its warm starts and whether it was primed."""

    def __init__(self, forward_map, starts, geometry):
        self.forward_map, self.starts, self.primed = forward_map, starts, False
        self.geometry = geometry  # lvuq.models.lvgeometry.Geometry: the samples' vertices
        self.nominal_shape: dict[str, float] = {}  # the geometry inputs' values of the fallback solution


def _set_origin(state: "_LVState", task: Mapping, params: Mapping[str, float], key: str | None,
                fiber_modes: np.ndarray | None) -> str:
    """The derivatives of the nominal solution with respect to the study's inputs, the origin of the worker's
    first-order warm starts (kept on disk beside the nominal solution); says whether computed or kept.

    The KL coefficients of a random fiber field are derivatives along ``fiber_modes`` (a row's: the change
    of the field per unit of each); without them (a warm-up) the origin of those inputs waits for the
    first sample. The geometry's inputs (a shape study's) are derivatives with respect to the reference
    vertices about the geometry of the nominal solution (:attr:`_LVState.nominal_shape`). Other inputs that
    are not parameters of the map get zero columns.
    """
    from lvuq.models.warmstarts import store_solution, stored_solution

    names = list(task["inputs"])
    etas = [n for n in names if n.startswith("eta_") and n not in params]
    if task.get("random_field") and etas and fiber_modes is None:
        return "deferred"
    directions = {n: fiber_modes[:, int(n[4:]) - 1] for n in etas
                  if n[4:].isdigit() and 1 <= int(n[4:]) <= fiber_modes.shape[1]} if etas else {}
    shape = state.nominal_shape
    own = [n for n in names if n in params or n in directions or n in shape]  # the map's parameters, KL, geometry
    fm, u0 = state.forward_map, state.starts.fallback
    text = f"{key}:derivatives:{','.join(names)}"
    if directions:  # the field's modes differ from study to study (sigma, length, truncation)
        text += ":" + hashlib.sha256(np.ascontiguousarray([directions[n] for n in names if n in directions],
                                                          dtype=float).tobytes()).hexdigest()
    if any(n in shape for n in names) and "shape_modes" in task["options"]:  # the columns follow the modes
        from lvuq.cachedir import file_sha256

        try:
            text += ":" + file_sha256(task["options"]["shape_modes"])
        except OSError:
            key = None
    skey = None if key is None else hashlib.sha256(text.encode()).hexdigest()
    S = stored_solution(skey, (fm.n_dofs, len(names)))
    how = "kept"
    if S is None:
        S = np.zeros((fm.n_dofs, len(names)))
        geometry = (shape, state.geometry.points) if any(n in shape for n in own) else None
        try:
            columns = fm.sensitivities(params, u0, own, fiber_directions=directions, shape=geometry) if own else None
        except InputError as exc:  # a step of the geometry gives no valid LV: no geometry columns
            log.info("no warm-start derivatives for the geometry inputs: %s", exc)
            own = [n for n in own if n not in shape]
            columns = fm.sensitivities(params, u0, own, fiber_directions=directions) if own else None
        if own:
            S[:, [names.index(n) for n in own]] = columns
        store_solution(skey, S)
        how = "computed"
    z0 = [float(params[n]) if n in params else shape.get(n, 0.0) for n in names]  # KL: 0 at the nominal field
    state.starts.set_origin(names, z0, u0, S)
    return how


def _nominal_key(opts: Mapping, params: Mapping[str, float]) -> str | None:
    """Key of the nominal solution of a forward map: its preflight key and the parameters (None: no mesh)."""
    base = _preflight_key(opts)
    if base is None:
        return None
    text = json.dumps({k: float(v) for k, v in sorted(params.items())}, sort_keys=True)
    return hashlib.sha256(f"{base}:nominal:{text}".encode()).hexdigest()


def _preflight_key(opts: Mapping) -> str | None:
    """sha256 of the mesh file's bytes, the forward map's options and lvuq's source (None: mesh unreadable).

    The ellipsoid family's template is made by lvuq's source from its resolution and layers: those stand
    for the file.
    """
    import lvuq
    from lvuq.cachedir import file_sha256

    if opts.get("geometry") == "ellipsoid":
        h = hashlib.sha256(f"ellipsoid:{opts.get('resolution', 'medium')}:{opts.get('layers')}".encode())
    else:
        try:
            h = hashlib.sha256(file_sha256(opts["mesh"]).encode())
        except (OSError, KeyError, TypeError):
            return None
    h.update(json.dumps(lv_map_kwargs(opts), sort_keys=True, default=str).encode())
    h.update(lvuq.__version__.encode())
    for src in sorted(Path(lvuq.__file__).parent.rglob("*.py")):  # any change of the code: a new key
        st = src.stat()
        h.update(f"{src.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()

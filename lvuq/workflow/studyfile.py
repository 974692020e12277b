"""The study file (``lvuq run STUDY.toml``, SPEC 4.8): parsing and validation.

:func:`load_study` reads a TOML study file with :mod:`tomllib`, checks every
key and value, and returns a frozen :class:`Study`. Every problem raises
:class:`~lvuq.errors.StudyFileError` with one line naming the file, the dotted
key (e.g. ``inputs.C.std``), the bad value and what is allowed. Paths are
relative to the study file.

For model ``"lv"``, inputs listed neither in ``[inputs]`` nor in ``[fixed]``
are held at their Model A means (:data:`MODEL_A`, SPEC 2.1). For the analytic
models, inputs not listed keep their standard distributions (U(-pi, pi) for
Ishigami, U(0, 1) for Sobol' G).

For model ``"lv"``, ``[model] warm_start`` (default true) starts each solve
of a worker from its previous converged displacement (see
:data:`lvuq.sweep.models.WARM_START_DEFAULT`).

Testing aids (analytic models only, ``[model]``): ``delay`` (seconds slept per
evaluation), ``fail_if`` (``{x1 = 2.0}``: the evaluation fails whenever
``x1 > 2.0``, on every attempt), ``fail_if_not_careful`` (same, but only on the
first, non-careful attempt), ``crash_if`` (same condition; the worker process
exits hard - an infrastructure loss, not a model failure) and ``call_log`` (a
folder, relative to the study file, where each evaluation of sample i appends
one line to ``<i>.log``). ``delay`` and ``call_log`` do not change results and
are left out of the spec hash.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

from lvuq.errors import StudyFileError
from lvuq.fem.elements import ELEMENTS
from lvuq.lv.model import MODEL_A
from lvuq.tomlcheck import MISSING, Checker, load_toml, show
from lvuq.uq.distributions import DISTRIBUTIONS
from lvuq.uq.adaptive import DEFAULT_MIN_RATIO
from lvuq.workflow.study import DesignSpec, Study

__all__ = ["MODELS", "RULES", "UNITS", "load_study", "study_from_doc"]

MODELS = ("lv", "ishigami", "sobol_g")
RULES = ("halton", "sobol", "random")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_TOP = ("study", "model", "fixed", "inputs", "random_field", "design", "correction")
#: Largest ``[design] spread`` of the collocation points (the Gaussian coordinate scaled by it).
MAX_SPREAD = 3.0
#: Largest PCE order and oversampling ratio a study may ask for (SPEC: N <= 3, N_s <= 4 M).
MAX_ORDER = 12
MAX_OVERSAMPLING = 20
#: LV inputs that must be positive (the Guccione parameters).
_POSITIVE_LV = ("C", "K", "bff", "bxx", "bfx")
_AIDS = ("delay", "fail_if", "fail_if_not_careful", "crash_if", "call_log")
_MODEL_KEYS = {
    "lv": ("mesh", "element", "pressure", "base_spring", "warm_start", "follower", "units", "groups"),
    "ishigami": ("a", "b") + _AIDS,
    "sobol_g": ("a", "d") + _AIDS,
}



def load_study(path: str | Path) -> Study:
    """Read and validate a study file; raises StudyFileError (one line) on any problem.

    A file with a ``[scan]`` table describes a collection of studies, not one
    (:func:`lvuq.workflow.scan.expand_scan`); it is refused here.
    """
    path = Path(path).resolve()
    doc = load_toml(path, StudyFileError)  # missing, unreadable, not UTF-8 or not TOML: one line
    if "scan" in doc:
        raise StudyFileError(f"{path}: scan = {show(doc['scan'])}: a [scan] file describes a collection of "
                             "studies; run it with `lvuq run` (lvuq.workflow.scan.expand_scan)")
    return study_from_doc(doc, path)


def study_from_doc(doc: dict, path: Path) -> Study:
    """Validate the parsed TOML document of a study file (``path`` for messages and relative paths)."""
    path = Path(path).resolve()
    ck = Checker(path, StudyFileError)
    ck.keys(doc, "", _TOP)
    st = ck.table(doc, "study")
    ck.keys(st, "study", ("name", "model", "description"))
    name = st.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        ck.fail("study.name", MISSING if name is None else name,
                "a name of letters, digits, '_', '.', '-' (starting with a letter or digit) is required")
    model = ck.choice(st, "model", "study", MODELS)
    options = _model_options(ck, ck.table(doc, "model"), model, path.parent)
    names, defaults = _model_inputs(model, options)
    fixed_t = ck.table(doc, "fixed")
    ck.keys(fixed_t, "fixed", tuple(names))
    fixed = {k: float(ck.number(fixed_t, k, "fixed", positive=(model == "lv" and k in _POSITIVE_LV)))
             for k in fixed_t}
    inputs_t = ck.table(doc, "inputs")
    ck.keys(inputs_t, "inputs", tuple(names))
    inputs = []
    for k, spec in inputs_t.items():
        if k in fixed:
            ck.fail(f"inputs.{k}", spec, f"{k!r} is also in [fixed]; an input is either uncertain or fixed")
        if not isinstance(spec, dict):
            ck.fail(f"inputs.{k}", spec, "must be a table with distribution and its parameters")
        inputs.append(_input(ck, k, spec))
    given = set(fixed) | set(inputs_t)
    for k in names:  # inputs not mentioned: Model A means (lv) or standard distributions
        if k in given:
            continue
        if model == "lv":
            fixed[k] = defaults[k]
        else:
            inputs.append(defaults[k])
    if model != "lv":  # analytic models: columns in the model's argument order
        order = {n: i for i, n in enumerate(names)}
        inputs.sort(key=lambda s: order[s["name"]])
        for aid in ("fail_if", "fail_if_not_careful", "crash_if"):
            for k in options.get(aid, {}):
                if k not in names:
                    ck.fail(f"model.{aid}.{k}", options[aid][k], f"allowed inputs: {', '.join(names)}")
    rf_t = doc.get("random_field")
    if not inputs and rf_t is None:
        ck.fail("inputs", {}, "at least one uncertain input (or a [random_field]) is required")
    random_field = None
    if rf_t is not None:
        if model != "lv":
            ck.fail("random_field", rf_t, "a random fiber field needs model = 'lv'")
        if not isinstance(rf_t, dict):
            ck.fail("random_field", rf_t, "must be a table")
        ck.keys(rf_t, "random_field", ("sigma", "length", "tol"))
        random_field = {"sigma": float(ck.number(rf_t, "sigma", "random_field", positive=True)),
                        "length": float(ck.number(rf_t, "length", "random_field", positive=True))}
        if "tol" in rf_t:
            tol = float(ck.number(rf_t, "tol", "random_field", positive=True))
            if tol >= 1:
                ck.fail("random_field.tol", tol, "must be in (0, 1)")
            random_field["tol"] = tol
    design = _design(ck, ck.table(doc, "design"))
    correction = _correction(ck, doc, name, design)
    return Study(path=path, name=name, model=model, options=options, inputs=tuple(inputs),
                 fixed=fixed, random_field=random_field, design=design, correction=correction)


def _correction(ck: Checker, doc: dict, name: str, design: DesignSpec) -> dict | None:
    """``[correction] low_fidelity = "study"``: a multi-fidelity study (:mod:`lvuq.uq.correction`)."""
    if "correction" not in doc:
        return None
    t = ck.table(doc, "correction")
    ck.keys(t, "correction", ("low_fidelity",))
    low = ck.string(t, "low_fidelity", "correction",
                    what="the name of the cheaper study (same store, same inputs) whose surrogates this study corrects")
    if not _NAME_RE.match(low):
        ck.fail("correction.low_fidelity", low, "a study name (letters, digits, '_', '.', '-') is required")
    if low == name:
        ck.fail("correction.low_fidelity", low, "a study cannot correct itself; name the cheaper study")
    if design.adaptive:
        ck.fail("correction.low_fidelity", low, "a correction needs a fixed design (no [design] target_error)")
    return {"low_fidelity": low}


def _input(ck: Checker, k: str, spec: dict) -> dict:
    pre = f"inputs.{k}"
    kind = ck.choice(spec, "distribution", pre, DISTRIBUTIONS)
    if kind == "uniform":
        ck.keys(spec, pre, ("distribution", "lower", "upper"))
        lo = float(ck.number(spec, "lower", pre))
        hi = float(ck.number(spec, "upper", pre))
        if lo >= hi:
            ck.fail(f"{pre}.lower", lo, f"must be < {pre}.upper = {hi!r}")
        return {"name": k, "distribution": kind, "lower": lo, "upper": hi}
    ck.keys(spec, pre, ("distribution", "mean", "std"))
    mean = float(ck.number(spec, "mean", pre, positive=(kind == "lognormal")))
    std = float(ck.number(spec, "std", pre, positive=True))
    return {"name": k, "distribution": kind, "mean": mean, "std": std}


def _model_options(ck: Checker, t: dict, model: str, base: Path) -> dict:
    ck.keys(t, "model", _MODEL_KEYS[model])
    if model == "lv":
        mesh = t.get("mesh")
        if not isinstance(mesh, str):
            ck.fail("model.mesh", MISSING if mesh is None else mesh, "a mesh file path is required")
        mesh_path = (base / mesh).resolve()
        if not mesh_path.is_file():
            ck.fail("model.mesh", mesh, f"file {mesh_path} does not exist (paths are relative to the study file)")
        opts = {"mesh": str(mesh_path),
                "element": ck.choice(t, "element", "model", ELEMENTS, "P1"),
                "pressure": float(ck.number(t, "pressure", "model", 2.0, positive=True)),
                "base_spring": float(ck.number(t, "base_spring", "model", 1.0, nonnegative=True))}
        for key in ("warm_start", "follower"):
            if key in t:
                opts[key] = ck.boolean(t, key, "model")
        if "units" in t:
            opts["units"] = ck.choice(t, "units", "model", UNITS)
        if "groups" in t:
            opts["groups"] = _groups(ck, ck.table(t, "groups", "model"))
        return opts
    opts: dict[str, Any] = {}
    if model == "ishigami":
        opts["a"] = float(ck.number(t, "a", "model", 7.0))
        opts["b"] = float(ck.number(t, "b", "model", 0.1))
    else:
        a = t.get("a")
        if a is not None:
            if not isinstance(a, list) or not a or any(
                    isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 for v in a):
                ck.fail("model.a", a, "must be a non-empty list of numbers >= 0")
            if "d" in t and t["d"] != len(a):
                ck.fail("model.d", t["d"], f"must equal len(model.a) = {len(a)}")
            opts["a"] = [float(v) for v in a]
        else:
            from lvuq.sweep.analytic import sobol_g_default_a

            opts["a"] = sobol_g_default_a(ck.integer(t, "d", "model", 8, 1))
    if "delay" in t:
        opts["delay"] = float(ck.number(t, "delay", "model", nonnegative=True))
    for aid in ("fail_if", "fail_if_not_careful", "crash_if"):
        if aid in t:
            v = t[aid]
            if not isinstance(v, dict) or not v:
                ck.fail(f"model.{aid}", v, "must be a table input = threshold (fails where input > threshold)")
            opts[aid] = {k: float(ck.number(v, k, f"model.{aid}")) for k in v}
    if "call_log" in t:
        if not isinstance(t["call_log"], str):
            ck.fail("model.call_log", t["call_log"], "must be a folder path")
        opts["call_log"] = str((base / t["call_log"]).resolve())
    return opts


def _model_inputs(model: str, options: dict) -> tuple[list[str], dict]:
    """Input names of a model and the default of each (a value or an input mapping)."""
    if model == "lv":
        return list(MODEL_A), {k: v[1] for k, v in MODEL_A.items()}
    from lvuq.sweep.analytic import ishigami_inputs, sobol_g_inputs

    specs = ishigami_inputs() if model == "ishigami" else sobol_g_inputs(len(options["a"]))
    return [s["name"] for s in specs], {s["name"]: s for s in specs}


def _design(ck: Checker, t: dict) -> DesignSpec:
    ck.keys(t, "design", tuple(f.name for f in dataclasses.fields(DesignSpec)))
    d = DesignSpec()

    def int_list(key, default):
        v = t.get(key, list(default))
        v = [v] if isinstance(v, int) and not isinstance(v, bool) else v
        if not isinstance(v, list) or not v or any(
                isinstance(o, bool) or not isinstance(o, int) or not 1 <= o <= MAX_ORDER for o in v):
            ck.fail(f"design.{key}", t.get(key), f"must be a non-empty list of integers from 1 to {MAX_ORDER}")
        return tuple(sorted(set(v)))

    orders = int_list("orders", d.orders)
    over = t.get("oversampling", list(d.oversampling))
    over = [over] if isinstance(over, (int, float)) and not isinstance(over, bool) else over
    if not isinstance(over, list) or not over or any(
            isinstance(r, bool) or not isinstance(r, (int, float)) or not 1 <= r <= MAX_OVERSAMPLING for r in over):
        ck.fail("design.oversampling", t.get("oversampling"),
                f"must be a non-empty list of numbers from 1 to {MAX_OVERSAMPLING}")
    rule = ck.choice(t, "rule", "design", RULES, d.rule)
    scramble = ck.boolean(t, "scramble", "design", d.scramble)
    batch = ck.integer(t, "batch", "design", None, 1) if "batch" in t else None
    target = float(ck.number(t, "target_error", "design", positive=True)) if "target_error" in t else None
    budget = ck.integer(t, "max_samples", "design", None, 1) if "max_samples" in t else None
    if budget is not None and target is None:
        ck.fail("design.max_samples", budget, "a budget needs design.target_error (an adaptive design)")
    if target is not None:  # adaptive (lvuq.uq.adaptive): orders / oversampling are optional bounds
        if budget is None:
            ck.fail("design.max_samples", MISSING, "an adaptive design (design.target_error) needs a budget: "
                    "the largest number of model runs in all roles")
        if "orders" not in t:
            orders = tuple(range(1, MAX_ORDER + 1))
        if "oversampling" not in t:
            over = [DEFAULT_MIN_RATIO]
    spread = float(ck.number(t, "spread", "design", positive=True)) if "spread" in t else d.spread
    if not 1.0 <= spread <= MAX_SPREAD:
        ck.fail("design.spread", t.get("spread"), f"must be a number from 1 to {MAX_SPREAD:g}")
    return DesignSpec(orders=orders, oversampling=tuple(sorted(set(over))), rule=rule,
                      validation=ck.integer(t, "validation", "design", d.validation, 0),
                      qmc=ck.integer(t, "qmc", "design", d.qmc, 0),
                      seed=ck.integer(t, "seed", "design", d.seed, 0), scramble=scramble,
                      batch=batch, target_error=target, max_samples=budget, spread=spread)


#: Length units of a mesh (``[model] units``); lvuq works in cm.
UNITS = ("cm", "mm", "m")
_LV_GROUPS = ("BASE", "ENDO", "EPI", "ENDORING", "EPIRING", "ENDOPT", "EPIPT", "MYOCARDIUM")


def _groups(ck: Checker, t: dict) -> dict:
    """``[model.groups]``: lvuq group name -> the mesh's group name or gmsh physical tag."""
    ck.keys(t, "model.groups", _LV_GROUPS)
    for k, v in t.items():
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            ck.fail(f"model.groups.{k}", v, "must be a group name of the mesh or an integer physical tag")
    return dict(t)

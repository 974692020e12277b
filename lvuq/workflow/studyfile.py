"""The study file (``lvuq run STUDY.toml``): parsing and validation.

:func:`load_study` reads a TOML study file with :mod:`tomllib`, checks every
key and value, and returns a frozen :class:`Study`. Every problem raises
:class:`~lvuq.errors.StudyFileError` with one line naming the file, the dotted
key (e.g. ``inputs.C.std``), the bad value and what is allowed. Paths are
relative to the study file.

The ``[model]`` table, the inputs a model takes and its QoIs belong to the
model kind (:mod:`lvuq.models`): for the LV model, inputs listed neither in
``[inputs]`` nor in ``[fixed]`` are held at their Model A means;
the analytic models keep their standard distributions (U(-pi, pi) for
Ishigami, U(0, 1) for Sobol' G); user models (``python``, ``command``) take
the inputs the study file names.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from lvuq.errors import StudyFileError, did_you_mean
from lvuq.lv.model import MODEL_A
from lvuq.models import MODELS, get_kind
from lvuq.models.lv import UNITS
from lvuq.tomlcheck import MISSING, REQUIRED, Checker, Key, declare, load_toml, show
from lvuq.uq.distributions import DISTRIBUTIONS
from lvuq.uq.adaptive import DEFAULT_MIN_RATIO
from lvuq.uq.selection import SURROGATES
from lvuq.workflow.study import DesignSpec, Study

__all__ = ["MODELS", "PRESETS", "RULES", "UNITS", "expand_presets", "load_study", "study_from_doc"]

RULES = ("halton", "sobol", "random")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_S = "study"
_TOP = declare(_S, "", [
    Key("study", "table", "the study's name, model kind and description", REQUIRED),
    Key("model", "table", "the model's options (by model kind, below)", {}),
    Key("fixed", "table", "inputs held at a value", {}),
    Key("inputs", "table", "the uncertain inputs: one [inputs.NAME] table each, or a preset", {}),
    Key("random_field", "table", "a random fiber-angle field whose KL coefficients become inputs (lv)"),
    Key("design", "table", "the samples and the PCE candidates", {}),
    Key("correction", "table", "a multi-fidelity study: the cheaper study this one corrects"),
])
_STUDY_KEYS = declare(_S, "study", [
    Key("name", "string", "the study's group in the store: letters, digits, '_', '.', '-'", REQUIRED),
    Key("model", "string", "the model kind", REQUIRED, choices=tuple(MODELS)),
    Key("description", "string", "free text, kept in the store"),
])
#: Largest ``[design] spread`` of the collocation points (the Gaussian coordinate scaled by it).
MAX_SPREAD = 3.0
#: Largest PCE order and oversampling ratio a study may ask for (the original study: N <= 3, N_s <= 4 M).
MAX_ORDER = 12
MAX_OVERSAMPLING = 20
_DIST_KEYS = declare(_S, "inputs.<name>", [
    Key("distribution", "string", "the input's distribution", REQUIRED, choices=tuple(DISTRIBUTIONS)),
    Key("mean", "number", "normal, lognormal: the mean of the variable itself (lognormal: > 0)"),
    Key("std", "number", "normal, lognormal: the standard deviation of the variable itself (> 0)"),
    Key("lower", "number", "uniform: the lower bound"),
    Key("upper", "number", "uniform: the upper bound (> lower)"),
])
_RF_KEYS = declare(_S, "random_field", [
    Key("sigma", "number", "standard deviation of the fiber-angle field", REQUIRED, "rad"),
    Key("length", "number", "correlation length of the squared-exponential covariance", REQUIRED, "cm"),
    Key("tol", "number", "relative residual trace of the pivoted Cholesky factorisation, in (0, 1)"),
])
_CORRECTION_KEYS = declare(_S, "correction", [
    Key("low_fidelity", "string", "the cheaper study of the same store (same inputs and QoIs) whose surrogates "
        "this study corrects; it runs first", REQUIRED),
])
_DESIGN_DOCS = {
    "orders": ("list", "PCE total orders to fit (integers 1-12); the analysis chooses per QoI", ""),
    "oversampling": ("list", "collocation samples per PCE term, numbers 1-20 (the largest order and ratio "
                     "set the collocation count)", ""),
    "rule": ("string", "low-discrepancy sequence of the samples", ""),
    "validation": ("integer", "held-out samples that measure each surrogate's error", ""),
    "qmc": ("integer", "quasi-Monte-Carlo samples that check the surrogate's std", ""),
    "seed": ("integer", "seed of the scrambling (one sequence per role)", ""),
    "scramble": ("boolean", "scramble the sequences (unscrambled Halton is degenerate in high dimensions)", ""),
    "batch": ("integer", "samples per Dask task; default: sized from the cost of the first tasks", ""),
    "target_error": ("number", "an adaptive design: add samples until every QoI's error is at most this "
                     "(relative MSE)", ""),
    "max_samples": ("integer", "an adaptive design's budget: model runs in all roles", ""),
    "spread": ("number", "collocation points with the Gaussian coordinate scaled by this (1-3)", ""),
    "surrogates": ("list", "the kinds of surrogate fitted (pce, gp: a Gaussian-process emulator); the analysis "
                   "chooses per QoI the one with the smaller validation error", ""),
}
_DESIGN_KEYS = declare(_S, "design", [
    Key(f.name, _DESIGN_DOCS[f.name][0], _DESIGN_DOCS[f.name][1],
        list(f.default) if isinstance(f.default, tuple) else f.default, _DESIGN_DOCS[f.name][2],
        RULES if f.name == "rule" else SURROGATES if f.name == "surrogates" else ())
    for f in dataclasses.fields(DesignSpec)])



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
    ck.keys(st, "study", _STUDY_KEYS)
    name = st.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        ck.fail("study.name", MISSING if name is None else name,
                "a name of letters, digits, '_', '.', '-' (starting with a letter or digit) is required")
    model = ck.choice(st, "model", "study", list(MODELS))
    kind = get_kind(model)
    options = kind.options(ck, ck.table(doc, "model"), path.parent)
    defaults = kind.inputs(options)
    doc = expand_presets(ck, doc, None if kind.free_inputs else defaults)
    fixed_t = ck.table(doc, "fixed")
    inputs_t = ck.table(doc, "inputs")
    if not kind.free_inputs:
        ck.keys(fixed_t, "fixed", tuple(defaults))
        ck.keys(inputs_t, "inputs", tuple(defaults))
    fixed = {}
    for k in fixed_t:
        _check_name(ck, f"fixed.{k}", k)
        fixed[k] = float(ck.number(fixed_t, k, "fixed"))
    inputs = []
    for k, spec in inputs_t.items():
        if k in fixed:
            ck.fail(f"inputs.{k}", spec, f"{k!r} is also in [fixed]; an input is either uncertain or fixed")
        if not isinstance(spec, dict):
            ck.fail(f"inputs.{k}", spec, "must be a table with distribution and its parameters")
        _check_name(ck, f"inputs.{k}", k)
        inputs.append(_input(ck, k, spec))
    given = set(fixed) | set(inputs_t)
    for k, default in defaults.items():  # inputs not mentioned: the kind's default (a value or a distribution)
        if k not in given:
            if isinstance(default, dict):
                inputs.append(default)
            else:
                fixed[k] = float(default)
    if any(isinstance(v, dict) for v in defaults.values()):  # columns in the model's argument order
        order = {n: i for i, n in enumerate(defaults)}
        inputs.sort(key=lambda s: order[s["name"]])
    kind.check_study(ck, options, inputs, fixed)
    rf_t = doc.get("random_field")
    if not inputs and rf_t is None:
        ck.fail("inputs", {}, "at least one uncertain input (or a [random_field]) is required")
    random_field = None
    if rf_t is not None:
        if not kind.random_field:
            ck.fail("random_field", rf_t, f"a random fiber field needs model = 'lv' (not {model!r})")
        if not isinstance(rf_t, dict):
            ck.fail("random_field", rf_t, "must be a table")
        ck.keys(rf_t, "random_field", _RF_KEYS)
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
    ck.keys(t, "correction", _CORRECTION_KEYS)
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




def _surrogates(ck: Checker, t: dict) -> tuple[str, ...]:
    """``[design] surrogates``: a non-empty list of distinct kinds, in :data:`SURROGATES`."""
    v = t.get("surrogates", ["pce"])
    if not isinstance(v, list) or not v or any(k not in SURROGATES for k in v) or len(set(v)) != len(v):
        bad = next((k for k in v if k not in SURROGATES), None) if isinstance(v, list) else None
        hint = f"; {did_you_mean(bad, SURROGATES)}" if isinstance(bad, str) else ""
        ck.fail("design.surrogates", v, f"must be a non-empty list of distinct kinds from {', '.join(SURROGATES)}{hint}")
    return tuple(k for k in SURROGATES if k in v)


def _design(ck: Checker, t: dict) -> DesignSpec:
    ck.keys(t, "design", _DESIGN_KEYS)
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
                      batch=batch, target_error=target, max_samples=budget, spread=spread,
                      surrogates=_surrogates(ck, t))


_INPUT_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _check_name(ck: Checker, where: str, name: str) -> None:
    """Input names are identifiers (they become keyword arguments and JSON keys of user models)."""
    if not _INPUT_NAME.match(name):
        ck.fail(where, name, "an input name of letters, digits and '_' (not starting with a digit) is required")


# ------------------------------------------------------------------ presets
#: ``[inputs] preset = NAME`` and ``[fixed] preset = NAME``: name -> the table it stands for.
PRESETS = {
    "inputs": {"model-a": lambda: {k: {"distribution": d, "mean": m, "std": sd} for k, (d, m, sd, _) in MODEL_A.items()}},
    "fixed": {"model-a-means": lambda: {k: m for k, (_, m, _, _) in MODEL_A.items()}},
}
_PRESET_DOC = {"inputs": "the nine Model A inputs with their distributions; [inputs.NAME] tables replace single entries",
               "fixed": "the nine Model A inputs at their means; keys of [fixed] replace single entries"}
for _table in ("inputs", "fixed"):
    declare(_S, _table, [Key("preset", "string", _PRESET_DOC[_table], choices=tuple(PRESETS[_table])),
                         Key("<name>", "table" if _table == "inputs" else "number",
                             "an input of the model: a distribution table" if _table == "inputs" else
                             "an input of the model held at this value")])
declare(_S, "fixed", [Key(k, "number", f"Model A input, mean {m:g}", m, "" if u == "-" else u)
                      for k, (_, m, _, u) in MODEL_A.items()], applies="lv")


def expand_presets(ck: Checker, doc: dict, accepts=None) -> dict:
    """The document with ``preset`` keys of ``[inputs]`` and ``[fixed]`` replaced by their tables.

    Entries written in the file win over the preset's: an ``[inputs.X]`` table
    replaces the preset's X (in its place), a ``[fixed]`` X removes X from an
    inputs preset, an ``[inputs.X]`` removes X from a fixed preset. The result is
    the study file one would write without presets (the same spec hash).
    ``accepts``: the input names of the model (None: any name), which a
    preset's inputs must be among.
    """
    tables = {t: doc.get(t) for t in ("inputs", "fixed")}
    if not any(isinstance(t, dict) and "preset" in t for t in tables.values()):
        return doc
    doc = dict(doc)
    explicit = {t: {k for k in (v if isinstance(v, dict) else {}) if k != "preset"} for t, v in tables.items()}
    from_preset: dict[str, set] = {}
    for table, other in (("inputs", "fixed"), ("fixed", "inputs")):
        given = tables[table]
        if not isinstance(given, dict) or "preset" not in given:
            continue
        name = ck.choice(given, "preset", table, PRESETS[table])
        expanded = PRESETS[table][name]()
        if accepts is not None and set(expanded) - set(accepts):
            ck.fail(f"{table}.preset", name, f"the Model A inputs; this model's inputs are {', '.join(accepts)}")
        for k, v in given.items():
            if k != "preset":
                expanded[k] = v
        doc[table] = {k: v for k, v in expanded.items() if k in explicit[table] or k not in explicit[other]}
        from_preset[table] = set(doc[table]) - explicit[table]
    both = from_preset.get("inputs", set()) & from_preset.get("fixed", set())
    if both:
        ck.fail("fixed.preset", tables["fixed"]["preset"], f"its inputs {', '.join(sorted(both))} are also in the "
                "inputs preset; list the ones to fix in [fixed] without a preset")
    return doc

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
import difflib
import hashlib
import json
import math
import re
from pathlib import Path
from typing import Any, Mapping

from lvuq.errors import StudyFileError
from lvuq.lv.model import LV_QOIS, MODEL_A
from lvuq.sweep.distributions import DISTRIBUTIONS

__all__ = [
    "MODEL_A",
    "LV_QOIS",
    "MODELS",
    "RULES",
    "DesignSpec",
    "Study",
    "load_study",
    "n_terms",
]

MODELS = ("lv", "ishigami", "sobol_g")
RULES = ("halton", "sobol", "random")
ELEMENTS = ("P1", "P2")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_TOP = ("study", "model", "fixed", "inputs", "random_field", "design")
#: Largest PCE order and oversampling ratio a study may ask for (SPEC: N <= 3, N_s <= 4 M).
MAX_ORDER = 12
MAX_OVERSAMPLING = 20
#: LV inputs that must be positive (the Guccione parameters).
_POSITIVE_LV = ("C", "K", "bff", "bxx", "bfx")
_AIDS = ("delay", "fail_if", "fail_if_not_careful", "crash_if", "call_log")
_MODEL_KEYS = {
    "lv": ("mesh", "element", "pressure", "base_spring", "warm_start"),
    "ishigami": ("a", "b") + _AIDS,
    "sobol_g": ("a", "d") + _AIDS,
}
_NOT_HASHED = ("delay", "call_log")


def n_terms(order: int, d: int) -> int:
    """Number of PCE terms of total degree <= order in d inputs, (N+d)!/(N! d!).

    >>> n_terms(2, 9)
    55
    """
    return math.comb(order + d, d)


@dataclasses.dataclass(frozen=True)
class DesignSpec:
    """The ``[design]`` table: PCE orders, oversampling ratios and sample counts."""

    orders: tuple[int, ...] = (1, 2, 3)
    oversampling: tuple[float, ...] = (1, 2, 3, 4)
    rule: str = "halton"
    validation: int = 50
    qmc: int = 200
    seed: int = 0
    scramble: bool = True

    def n_collocation(self, d: int) -> int:
        """Length of the nested collocation sequence for d uncertain inputs."""
        return max(math.ceil(r * n_terms(n, d) - 1e-9) for n in self.orders for r in self.oversampling)


@dataclasses.dataclass(frozen=True)
class Study:
    """A validated study.

    Attributes
    ----------
    path : the study file (absolute). name : the group in the store.
    model : "lv", "ishigami" or "sobol_g". options : the ``[model]`` table with
    defaults filled in and paths resolved (absolute). inputs : uncertain input
    mappings in column order (format of :mod:`lvuq.sweep.distributions`).
    fixed : name -> value of inputs held fixed. random_field : ``{"sigma",
    "length", "tol"}`` (rad, cm) or None; once the KL basis is known also
    ``"n_kl"`` (and the ``eta_k`` are in ``inputs``). design : the design table.
    """

    path: Path
    name: str
    model: str
    options: Mapping[str, Any]
    inputs: tuple[Mapping[str, Any], ...]
    fixed: Mapping[str, float]
    random_field: Mapping[str, Any] | None
    design: DesignSpec

    @property
    def input_names(self) -> list[str]:
        return [s["name"] for s in self.inputs]

    @property
    def qois(self) -> list[str]:
        return list(LV_QOIS) if self.model == "lv" else ["y"]

    @property
    def n_collocation(self) -> int:
        return self.design.n_collocation(len(self.inputs))

    @property
    def n_samples(self) -> int:
        return self.n_collocation + self.design.validation + self.design.qmc

    def with_kl(self, n_kl: int) -> "Study":
        """This study with the KL coefficients eta_1..eta_n added as standard normals."""
        if self.random_field is None:
            raise ValueError("study has no [random_field]")
        base = [s for s in self.inputs if not s["name"].startswith("eta_")]
        eta = [{"name": f"eta_{k}", "distribution": "normal", "mean": 0.0, "std": 1.0}
               for k in range(1, n_kl + 1)]
        rf = dict(self.random_field, n_kl=int(n_kl))
        return dataclasses.replace(self, inputs=tuple(base + eta), random_field=rf)

    def spec(self) -> dict:
        """The whole study as a JSON-able dict (paths resolved)."""
        return {
            "study": {"name": self.name, "model": self.model},
            "model": _jsonable(dict(self.options)),
            "fixed": dict(self.fixed),
            "inputs": [dict(s) for s in self.inputs],
            "random_field": None if self.random_field is None else dict(self.random_field),
            "design": _jsonable(dataclasses.asdict(self.design)),
        }

    def spec_hash(self) -> str:
        """sha256 of the canonical spec without sample counts and testing aids.

        Left out: ``design.orders/oversampling/validation/qmc`` (changing them
        only extends a study), ``model.delay``/``model.call_log``, the KL
        ``n_kl`` and ``eta`` inputs (they follow from the rest). The mesh is
        hashed by content, so a moved project keeps its studies.
        """
        spec = self.spec()
        for k in ("orders", "oversampling", "validation", "qmc"):
            spec["design"].pop(k)
        for k in _NOT_HASHED:
            spec["model"].pop(k, None)
        spec["inputs"] = [s for s in spec["inputs"] if not s["name"].startswith("eta_")]
        if spec["random_field"]:
            spec["random_field"].pop("n_kl", None)
        if "mesh" in spec["model"]:
            spec["model"]["mesh"] = _file_sha256(Path(spec["model"]["mesh"]))
        text = json.dumps(spec, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ------------------------------------------------------------------ checking
class _Checker:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, value, allowed: str):
        raise StudyFileError(f"{self.path}: {key} = {_show(value)}: {allowed}")

    def keys(self, table: Mapping, prefix: str, allowed: tuple[str, ...]):
        for k in table:
            if k not in allowed:
                hint = difflib.get_close_matches(k, allowed, n=1)
                dym = f"did you mean {hint[0]!r}? " if hint else ""
                key = f"{prefix}.{k}" if prefix else k
                raise StudyFileError(f"{self.path}: unknown key {key!r} = {_show(table[k])}: "
                                     f"{dym}allowed: {', '.join(allowed)}")

    def table(self, doc: Mapping, key: str, dotted: str) -> dict:
        v = doc.get(key, {})
        if not isinstance(v, dict):
            self.fail(dotted, v, "must be a table")
        return v

    def number(self, table, key, dotted, default=None, positive=False, nonneg=False):
        v = table.get(key, default)
        if v is None:
            self.fail(dotted, "<missing>", "a number is required")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(dotted, v, "must be a finite number")
        if positive and not v > 0:
            self.fail(dotted, v, "must be > 0")
        if nonneg and v < 0:
            self.fail(dotted, v, "must be >= 0")
        return float(v)

    def integer(self, table, key, dotted, default, minimum):
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            self.fail(dotted, v, f"must be an integer >= {minimum}")
        return int(v)

    def choice(self, table, key, dotted, choices, default=None):
        v = table.get(key, default)
        if v not in choices:
            hint = difflib.get_close_matches(str(v), choices, n=1) if isinstance(v, str) else []
            dym = f"did you mean {hint[0]!r}? " if hint else ""
            self.fail(dotted, "<missing>" if v is None else v, f"{dym}allowed: {', '.join(choices)}")
        return v


def _show(v) -> str:
    s = repr(v) if not isinstance(v, str) or v != "<missing>" else v
    return s if len(s) <= 80 else s[:77] + "..."


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; raises StudyFileError (one line) on any problem."""
    from lvuq.tomlcheck import load_toml

    path = Path(path).resolve()
    doc = load_toml(path, StudyFileError)  # missing, unreadable, not UTF-8 or not TOML: one line
    ck = _Checker(path)
    ck.keys(doc, "", _TOP)
    st = ck.table(doc, "study", "study")
    ck.keys(st, "study", ("name", "model", "description"))
    name = st.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        ck.fail("study.name", "<missing>" if name is None else name,
                "a name of letters, digits, '_', '.', '-' (starting with a letter or digit) is required")
    model = ck.choice(st, "model", "study.model", MODELS)
    options = _model_options(ck, ck.table(doc, "model", "model"), model, path.parent)
    names, defaults = _model_inputs(model, options)
    fixed_t = ck.table(doc, "fixed", "fixed")
    ck.keys(fixed_t, "fixed", tuple(names))
    fixed = {k: ck.number(fixed_t, k, f"fixed.{k}", positive=(model == "lv" and k in _POSITIVE_LV))
             for k in fixed_t}
    inputs_t = ck.table(doc, "inputs", "inputs")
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
        random_field = {"sigma": ck.number(rf_t, "sigma", "random_field.sigma", positive=True),
                        "length": ck.number(rf_t, "length", "random_field.length", positive=True)}
        if "tol" in rf_t:
            tol = ck.number(rf_t, "tol", "random_field.tol", positive=True)
            if tol >= 1:
                ck.fail("random_field.tol", tol, "must be in (0, 1)")
            random_field["tol"] = tol
    design = _design(ck, ck.table(doc, "design", "design"))
    return Study(path=path, name=name, model=model, options=options, inputs=tuple(inputs),
                 fixed=fixed, random_field=random_field, design=design)


def _input(ck: _Checker, k: str, spec: dict) -> dict:
    pre = f"inputs.{k}"
    kind = ck.choice(spec, "distribution", f"{pre}.distribution", DISTRIBUTIONS)
    if kind == "uniform":
        ck.keys(spec, pre, ("distribution", "lower", "upper"))
        lo = ck.number(spec, "lower", f"{pre}.lower")
        hi = ck.number(spec, "upper", f"{pre}.upper")
        if lo >= hi:
            ck.fail(f"{pre}.lower", lo, f"must be < {pre}.upper = {hi!r}")
        return {"name": k, "distribution": kind, "lower": lo, "upper": hi}
    ck.keys(spec, pre, ("distribution", "mean", "std"))
    mean = ck.number(spec, "mean", f"{pre}.mean", positive=(kind == "lognormal"))
    std = ck.number(spec, "std", f"{pre}.std", positive=True)
    return {"name": k, "distribution": kind, "mean": mean, "std": std}


def _model_options(ck: _Checker, t: dict, model: str, base: Path) -> dict:
    ck.keys(t, "model", _MODEL_KEYS[model])
    if model == "lv":
        mesh = t.get("mesh")
        if not isinstance(mesh, str):
            ck.fail("model.mesh", "<missing>" if mesh is None else mesh, "a mesh file path is required")
        mesh_path = (base / mesh).resolve()
        if not mesh_path.is_file():
            ck.fail("model.mesh", mesh, f"file {mesh_path} does not exist (paths are relative to the study file)")
        opts = {"mesh": str(mesh_path),
                "element": ck.choice(t, "element", "model.element", ELEMENTS, "P1"),
                "pressure": ck.number(t, "pressure", "model.pressure", 2.0, positive=True),
                "base_spring": ck.number(t, "base_spring", "model.base_spring", 1.0, nonneg=True)}
        if "warm_start" in t:
            if not isinstance(t["warm_start"], bool):
                ck.fail("model.warm_start", t["warm_start"], "must be true or false")
            opts["warm_start"] = t["warm_start"]
        return opts
    opts: dict[str, Any] = {}
    if model == "ishigami":
        opts["a"] = ck.number(t, "a", "model.a", 7.0)
        opts["b"] = ck.number(t, "b", "model.b", 0.1)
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

            opts["a"] = sobol_g_default_a(ck.integer(t, "d", "model.d", 8, 1))
    if "delay" in t:
        opts["delay"] = ck.number(t, "delay", "model.delay", nonneg=True)
    for aid in ("fail_if", "fail_if_not_careful", "crash_if"):
        if aid in t:
            v = t[aid]
            if not isinstance(v, dict) or not v:
                ck.fail(f"model.{aid}", v, "must be a table input = threshold (fails where input > threshold)")
            opts[aid] = {k: ck.number(v, k, f"model.{aid}.{k}") for k in v}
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


def _design(ck: _Checker, t: dict) -> DesignSpec:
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
    rule = ck.choice(t, "rule", "design.rule", RULES, d.rule)
    scramble = t.get("scramble", d.scramble)
    if not isinstance(scramble, bool):
        ck.fail("design.scramble", scramble, "must be true or false")
    return DesignSpec(orders=orders, oversampling=tuple(sorted(set(over))), rule=rule,
                      validation=ck.integer(t, "validation", "design.validation", d.validation, 0),
                      qmc=ck.integer(t, "qmc", "design.qmc", d.qmc, 0),
                      seed=ck.integer(t, "seed", "design.seed", d.seed, 0), scramble=scramble)

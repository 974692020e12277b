"""What every model kind of a study is: the interface of the registry's entries.

A *model kind* (``[study] model = "..."``) is a small object that knows its
``[model]`` keys and checks them (:meth:`ModelKind.options`), declares its
inputs (:meth:`ModelKind.inputs`) and QoIs (:meth:`ModelKind.qois`), builds
once in the driver whatever proves the study runnable
(:meth:`ModelKind.preflight`), prepares once per worker
(:meth:`ModelKind.prepare`) and evaluates rows (:meth:`ModelKind.evaluate_rows`).
Callers never branch on the kind's name: they ask the kind.

QoIs are scalars or fixed-length vectors (:class:`QoI`); the store holds each
component as one column of its ``y`` array (sample x qoi), named ``name`` for a
scalar and ``name[k]`` (k = 0..size-1) for a vector component
(:func:`qoi_columns`).
"""

from __future__ import annotations

import contextlib
import math
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from lvuq.tomlcheck import REQUIRED, Checker, Key, declare

__all__ = ["ANY_THREAD", "Evaluation", "ModelKind", "QoI", "Row", "for_any_thread", "qoi_columns", "parse_qois",
           "split_column", "thread_slot", "to_columns"]

#: The thread slot of a state prepared for whichever thread of the process asks for it first (:func:`for_any_thread`)
ANY_THREAD = 0

_slot_override: list[int] = []


def thread_slot() -> int:
    """The last element of the key of a state that belongs to one thread (:meth:`ModelKind.prepare_key`): this
    thread's identity, or :data:`ANY_THREAD` inside :func:`for_any_thread`."""
    return _slot_override[-1] if _slot_override else threading.get_ident()


@contextlib.contextmanager
def for_any_thread():
    """Prepare states for the first thread that asks for them (:func:`lvuq.models.registry.prepared`): the
    fork server of the workers primes a model before it forks them (:mod:`lvuq.workflow.workerprime`), and
    the worker's thread that runs their tasks then takes it. Only for a process of one thread."""
    _slot_override.append(ANY_THREAD)
    try:
        yield
    finally:
        _slot_override.pop()

_QOI_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class QoI:
    """One quantity of interest: a name and its length (1 for a scalar).

    A vector QoI may give the abscissa of its components (``axis``, e.g. the
    pressures of a pressure-volume curve) and its label (``axis_label``).
    """

    name: str
    size: int = 1
    vector: bool = False
    axis: tuple[float, ...] = ()
    axis_label: str = ""

    def columns(self) -> list[str]:
        """The store's column names of this QoI."""
        return [f"{self.name}[{k}]" for k in range(self.size)] if self.vector else [self.name]


def qoi_columns(qois: Sequence[QoI]) -> list[str]:
    """Column names of the QoIs, in order (a vector QoI ``c`` of size 3: ``c[0], c[1], c[2]``).

    >>> qoi_columns([QoI("y"), QoI("curve", 3, vector=True)])
    ['y', 'curve[0]', 'curve[1]', 'curve[2]']
    """
    return [c for q in qois for c in q.columns()]


def split_column(column: str) -> tuple[str, int | None]:
    """``"curve[3]"`` -> ``("curve", 3)``, ``"y"`` -> ``("y", None)``.

    >>> split_column("curve[3]"), split_column("y")
    (('curve', 3), ('y', None))
    """
    m = re.match(r"^(.*)\[(\d+)\]$", column)
    return (m.group(1), int(m.group(2))) if m else (column, None)


#: The keys of a vector QoI's table in ``[model] qois`` (the key reference lists them).
QOI_ENTRY_KEYS = declare("study", "model.qois", [
    Key("name", "string", "the vector QoI's name", REQUIRED),
    Key("size", "integer", "its length (>= 1)", REQUIRED)])


def parse_qois(ck: Checker, value: Any, where: str) -> list[QoI]:
    """``[model] qois = ["y", {name = "curve", size = 20}]``: the declared QoIs, checked."""
    if not isinstance(value, list) or not value:
        ck.fail(where, value, 'a non-empty list of QoI names or {name = "...", size = N} tables is required')
    out: list[QoI] = []
    for k, item in enumerate(value):
        at = f"{where}[{k}]"
        if isinstance(item, dict):
            ck.keys(item, at, QOI_ENTRY_KEYS)
            name = ck.string(item, "name", at, what="a QoI name is required")
            size = ck.integer(item, "size", at, None, 1)
            q = QoI(name, size, vector=True)
        elif isinstance(item, str):
            name, q = item, QoI(item)
        else:
            ck.fail(at, item, 'must be a QoI name or a table {name = "...", size = N}')
        if not _QOI_NAME.match(name):
            ck.fail(at, name, "a QoI name of letters, digits and '_' (not starting with a digit) is required")
        if name in {o.name for o in out}:
            ck.fail(at, name, f"QoI {name!r} is declared twice")
        out.append(q)
    return out


def to_columns(qois: Sequence[QoI], values: Mapping[str, Any]) -> tuple[list[float], str]:
    """A model's returned mapping as the row of QoI columns, or ``([], reason)`` when it is not usable.

    Every declared QoI must be present and finite; a vector must have its
    declared length. Extra names are ignored.

    >>> to_columns([QoI("y"), QoI("c", 2, vector=True)], {"y": 1, "c": [2.0, 3.0]})
    ([1.0, 2.0, 3.0], '')
    >>> to_columns([QoI("y")], {"y": float("nan")})[1]
    'QoI y is not finite: nan'
    """
    if not isinstance(values, Mapping):
        return [], f"the model returned {type(values).__name__}, not a mapping of QoI name -> value"
    row: list[float] = []
    for q in qois:
        if q.name not in values:
            return [], f"QoI {q.name} missing from the model's output (got: {', '.join(map(str, values)) or 'nothing'})"
        v = values[q.name]
        try:
            arr = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return [], f"QoI {q.name} is not a number: {str(v)[:80]}"
        if q.vector:
            if arr.ndim != 1 or arr.shape[0] != q.size:
                return [], f"QoI {q.name} has shape {arr.shape}; declared size {q.size}"
        elif arr.ndim != 0:
            return [], f"QoI {q.name} has shape {arr.shape}; declared a scalar"
        bad = ~np.isfinite(arr.ravel())
        if bad.any():
            return [], f"QoI {q.name} is not finite: {float(arr.ravel()[bad][0])!r}"
        row.extend(float(x) for x in arr.ravel())
    return row, ""


@dataclass
class Evaluation:
    """Result of one model evaluation: the QoI columns (in the study's order) or the reason of a failure."""

    y: list[float]
    converged: bool
    reason: str = ""
    newton_iterations: int = 0
    wall_time: float = 0.0
    extra: dict = field(default_factory=dict)

    @classmethod
    def failed(cls, n_columns: int, reason: str, wall_time: float = 0.0, iterations: int = 0) -> "Evaluation":
        return cls([math.nan] * n_columns, False, reason, iterations, wall_time)


@dataclass(frozen=True)
class Row:
    """One sample to evaluate: its index, its inputs by name and the attempt.

    ``values`` holds every input the model takes (fixed and uncertain);
    ``coordinates`` the sample's uncertain inputs in column order (warm-start
    distances); ``fiber_angle`` the random fiber field at this sample (LV
    studies with a ``[random_field]``), else None; ``fiber_modes`` that
    field's change per unit of each KL coefficient ``eta_k`` (n_vertices,
    n_kl; the field is ``fiber_modes @ eta``), else None.
    """

    sample: int
    values: Mapping[str, float]
    coordinates: tuple[float, ...] = ()
    attempt: int = 1
    careful: bool = False
    fiber_angle: Any = None
    fiber_modes: Any = None


class ModelKind:
    """Base of the registry's entries; subclasses override what differs.

    Attributes
    ----------
    name : the ``[study] model`` value.
    keys : the declared ``[model]`` keys (:class:`lvuq.tomlcheck.Key`).
    free_inputs : inputs are any names the study file gives (user models).
    careful_retry : a failed evaluation is retried once with careful settings
        (the LV solver's smaller load steps); False where a retry would only
        repeat the same failure.
    random_field : the kind accepts a ``[random_field]``.
    near_first : a worker's samples cost less one after another when they are
        near (warm starts): the runner orders them by a nearest-neighbour chain
        (:func:`lvuq.sweep.runner.near_first`).
    description : one line for the docs and ``lvuq init``.
    """

    name: str = ""
    keys: tuple[Key, ...] = ()
    free_inputs = False
    careful_retry = False
    random_field = False
    near_first = False
    description = ""

    # ---------------------------------------------------------------- study file (driver)
    def options(self, ck: Checker, table: Mapping, base: Path) -> dict:
        """The checked ``[model]`` table with defaults filled in and paths resolved (absolute)."""
        ck.keys(table, "model", self.keys)
        return dict(table)

    def inputs(self, options: Mapping) -> dict[str, Any]:
        """Input name -> default: a number (the input is fixed at it unless the study says
        otherwise) or an input mapping (uncertain by default). Empty for free inputs."""
        return {}

    def check_study(self, ck: Checker, options: Mapping, inputs: Sequence[Mapping], fixed: Mapping) -> None:
        """Checks that need the whole study (inputs named in options, ...)."""

    def qois(self, options: Mapping) -> list[QoI]:
        raise NotImplementedError

    def model_inputs(self, options: Mapping, fixed: Mapping, inputs: Sequence[str]) -> list[str]:
        """The names the model is evaluated with, in its argument order."""
        names = list(self.inputs(options)) or [*fixed, *inputs]
        return names

    def hashed_files(self, options: Mapping) -> tuple[str, ...]:
        """``[model]`` keys naming files whose *content* (not path) identifies the study."""
        return ()

    def unhashed_keys(self) -> tuple[str, ...]:
        """``[model]`` keys that do not change results (left out of the spec hash)."""
        return ()

    def block_size(self, n_samples: int, batch: int | None) -> int:
        """Samples per chunk of the worker-written arrays (fixed for a study's lifetime)."""
        return 1

    def import_dirs(self, options: Mapping) -> list[str]:
        """Folders put on the import path of the driver and every worker."""
        return []

    # ---------------------------------------------------------------- driver and workers
    def preflight(self, task: Mapping) -> None:
        """Prove in the driver that the study can run (raise an InputError in one line)."""

    def prepare(self, task: Mapping) -> Any:
        """What a worker builds once for the task's model (cached by :mod:`lvuq.models.registry`)."""
        return None

    def primed_before_fork(self, task: Mapping) -> bool:
        """Whether the workers' fork server may build and prime this task's state before it forks the workers
        (:mod:`lvuq.workflow.workerprime`): only a state whose preparation imports no user module and starts
        no thread (default False)."""
        return False

    def prepare_key(self, task: Mapping) -> tuple:
        """Identity of the prepared state: equal keys share one state in a worker. A state that one thread
        of a worker must not share with another ends its key with :func:`thread_slot`."""
        return (self.name, repr(sorted(task["options"].items())))

    def evaluate(self, state: Any, task: Mapping, row: Row) -> Evaluation:
        raise NotImplementedError

    def evaluate_rows(self, state: Any, task: Mapping, rows: Sequence[Row]) -> list[Evaluation]:
        """Evaluate a batch of rows (default: one after the other)."""
        return [self.evaluate(state, task, r) for r in rows]

    def warm_up(self, state: Any, task: Mapping) -> dict:
        """Prime a worker before its first sample (optional); returns what was done."""
        return {"built": state is not None}

    def dry_run(self, task: Mapping, values: Mapping[str, float]) -> Evaluation | None:
        """Evaluate one sample in the driver's process for ``lvuq run --dry-run`` (None: not done)."""
        return None


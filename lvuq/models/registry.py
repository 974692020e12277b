"""The one registry of model kinds: ``[study] model = NAME`` -> the kind that knows its keys.

Built in: ``lv`` (lvuq's FE model), ``ishigami``, ``sobol_g`` (analytic test
functions); user models: ``python`` (a function) and ``command`` (a program).
A new kind is a :class:`~lvuq.models.base.ModelKind` subclass added to
:data:`MODELS`; nothing else branches on a model's name.

A worker prepares each kind's state once (:func:`prepared`: the LV forward map,
an imported function) and keeps it for the studies that follow, the
:data:`KEEP_PREPARED` used last (a worker of a cluster kept running between
studies, ``lvuq cluster start``, would otherwise keep every mesh it ever saw). A state prepared for any
thread (:func:`lvuq.models.base.for_any_thread`: by the workers' fork server, before it forked them) goes
to the first thread that asks for it.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any, Mapping

from lvuq.errors import did_you_mean
from lvuq.models.base import ANY_THREAD, ModelKind, thread_slot
from lvuq.models.command import CommandKind
from lvuq.models.lv import LVKind
from lvuq.models.testfunctions import IshigamiKind, SobolGKind
from lvuq.models.user import PythonKind
from lvuq.tomlcheck import declare

__all__ = ["MODELS", "clear_prepared", "get_kind", "prepared", "prepared_states"]

#: name -> kind, in the order the docs list them
MODELS: dict[str, ModelKind] = {k.name: k for k in (LVKind(), IshigamiKind(), SobolGKind(), PythonKind(),
                                                     CommandKind())}
for _kind in MODELS.values():
    declare("study", "model", _kind.keys, applies=_kind.name)

#: Prepared states a worker keeps (the least recently used goes first).
KEEP_PREPARED = 4

_PREPARED: OrderedDict[tuple, Any] = OrderedDict()


def get_kind(name: str) -> ModelKind:
    """The kind registered as ``name``; KeyError with a did-you-mean otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"model {name!r}: {did_you_mean(name, list(MODELS))}") from None


def prepared(task: Mapping) -> tuple[ModelKind, Any]:
    """The kind of ``task`` and this process's prepared state for it (built on first use)."""
    from lvuq.hooks import add_import_dirs

    kind = get_kind(task["model"])
    key = kind.prepare_key(task)
    if key not in _PREPARED and key and key[-1] == thread_slot():
        spare = (*key[:-1], ANY_THREAD)  # prepared for whichever thread asks first (base.for_any_thread)
        if spare in _PREPARED:
            _PREPARED[key] = _PREPARED.pop(spare)
    if key not in _PREPARED:
        add_import_dirs(kind.import_dirs(task["options"]))
        _PREPARED[key] = kind.prepare(task)
        while len(_PREPARED) > KEEP_PREPARED:
            _PREPARED.popitem(last=False)
    _PREPARED.move_to_end(key)
    return kind, _PREPARED[key]


def prepared_states() -> dict[tuple, Any]:
    """This process's prepared states (key -> state), for tests and diagnostics."""
    return _PREPARED


def clear_prepared() -> None:
    """Forget every prepared state of this process (forward maps, warm starts, imports)."""
    _PREPARED.clear()

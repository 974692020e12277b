"""Names of a package loaded on first use (PEP 562), so that importing one small module of it does not import
what its other modules need (scipy.sparse for the solvers, say, on a study's driver)."""

from __future__ import annotations

import importlib
from typing import Callable, Mapping

__all__ = ["lazy_names"]


def lazy_names(package: str, homes: Mapping[str, str], names: list[str]) -> tuple[Callable, Callable]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` whose public ``name`` lives in submodule
    ``homes[name]``; another attribute is looked up as a submodule (as an eager ``__init__`` made them)."""
    namespace = importlib.import_module(package).__dict__

    def __getattr__(name: str):
        if name in homes:
            value = getattr(importlib.import_module(f"{package}.{homes[name]}"), name)
            namespace[name] = value
            return value
        try:
            return importlib.import_module(f"{package}.{name}")
        except ModuleNotFoundError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(names))

    return __getattr__, __dir__

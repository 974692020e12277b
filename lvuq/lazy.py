"""Names of a package loaded on first use (PEP 562), so that importing one small module of it does not import
what its other modules need (scipy.sparse for the solvers, say, on a study's driver)."""

from __future__ import annotations

import importlib
import sys
import types
from typing import Callable, Mapping

__all__ = ["lazy_names"]


def lazy_names(package: str, homes: Mapping[str, str], names: list[str]) -> tuple[Callable, Callable]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` whose public ``name`` lives in submodule
    ``homes[name]``; another attribute is looked up as a submodule (as an eager ``__init__`` made them).

    A public name that is also its submodule's name (``lvuq.fibers.ldrb``, the function of module
    ``ldrb``) stays the function when that submodule is imported: the import system then binds the
    module to the package, and the package keeps the function instead, as an eager ``from .ldrb import
    ldrb`` did.
    """
    module = sys.modules[package]
    namespace = module.__dict__
    shadowed = {name for name, home in homes.items() if name == home}
    if shadowed:
        class _Package(types.ModuleType):
            def __setattr__(self, name, value):
                if (name in shadowed and isinstance(value, types.ModuleType)
                        and value.__name__ == f"{package}.{name}" and hasattr(value, name)):
                    value = getattr(value, name)
                super().__setattr__(name, value)

        module.__class__ = _Package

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

"""The layering of docs/architecture.md, checked on the source: who may import whom, no cycles.

Every ``import lvuq...`` / ``from lvuq... import`` in every module counts,
including those inside functions.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "lvuq"

#: layer -> the layers it may import (itself included). "base" = lvuq, cachedir, errors, hooks, jsonsafe, lazy, stophook, tomlcheck.
ALLOWED = {
    "base": {"base"},
    "fem": {"base", "fem"},
    "mechanics": {"base", "fem", "mechanics"},
    "fibers": {"base", "fem", "fibers"},
    "lv": {"base", "fem", "mechanics", "fibers", "lv"},
    "problemfile": {"base", "fem", "mechanics", "fibers", "lv", "problemfile"},
    "uq": {"base", "uq"},
    "models": {"base", "fem", "mechanics", "fibers", "lv", "models"},
    "sweep": {"base", "fem", "mechanics", "fibers", "lv", "models", "sweep"},
    "workflow": {"base", "fem", "mechanics", "fibers", "lv", "models", "sweep", "uq", "workflow"},
    "cli": {"base", "fem", "mechanics", "fibers", "lv", "models", "problemfile", "sweep", "uq", "workflow", "cli"},
}
BASE = {"lvuq", "lvuq.cachedir", "lvuq.errors", "lvuq.hooks", "lvuq.jsonsafe", "lvuq.lazy", "lvuq.stophook", "lvuq.tomlcheck"}


def modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def layer(module: str) -> str:
    if module in BASE:
        return "base"
    if module == "lvuq.__main__":  # ``python -m lvuq``: the command line
        return "cli"
    return module.split(".")[1]


def imports(path: Path, known: set[str]) -> set[str]:
    """lvuq modules imported anywhere in a file (``from a import b`` counts a.b when it is a module)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "lvuq"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "lvuq":
            subs = {f"{node.module}.{a.name}" for a in node.names} & known
            found |= subs or {node.module}
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {m: {i for i in imports(p, known) if i != m} for m, p in mods.items()}


def test_every_module_has_a_layer():
    assert set(layer(m) for m in modules()) <= set(ALLOWED)


def test_imports_follow_the_layers():
    bad = [f"{m} ({layer(m)}) imports {i} ({layer(i)})"
           for m, deps in graph().items() for i in sorted(deps) if layer(i) not in ALLOWED[layer(m)]]
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    """No cycle between modules; a package's ``__init__`` re-exporting its own modules is no edge back."""
    g = {m: {i for i in deps if not m.startswith(i + ".")} for m, deps in graph().items()}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_importing_uq_loads_no_other_layer():
    code = ("import sys, lvuq.uq; mods = sorted(m for m in sys.modules if m.startswith('lvuq.') "
            "and not m.startswith('lvuq.uq') and m not in ('lvuq.errors', 'lvuq.jsonsafe')); "
            "heavy = [m for m in ('chaospy', 'scipy', 'dask', 'zarr') if m in sys.modules]; print(mods, heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[] []", out

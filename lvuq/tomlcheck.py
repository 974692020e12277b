"""Validation helpers for TOML input files (problem and study files).

Every check raises the given :class:`lvuq.errors.InputError` subclass with one
line naming the file, the dotted key, the bad value and what is allowed.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping

from lvuq.errors import InputError

__all__ = ["load_toml", "check_keys", "get_number", "get_table", "get_list"]


def load_toml(path: Path, error: type[InputError]) -> dict:
    """Parse a TOML file; a missing or malformed file is an ``error``."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: file not found")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file: {exc}") from None


def check_keys(table: Mapping, allowed: Iterable[str], where: str, path: Path,
               error: type[InputError]) -> None:
    """Refuse keys of ``table`` that are not ``allowed`` (with a "did you mean").

    >>> from lvuq.errors import ProblemFileError
    >>> try:
    ...     check_keys({"elemnt": "P1"}, ["element", "mesh"], "", Path("p.toml"), ProblemFileError)
    ... except ProblemFileError as e:
    ...     print(e)
    p.toml: unknown key 'elemnt' (did you mean 'element'?); allowed: element, mesh
    """
    allowed = list(allowed)
    for key in table:
        if key not in allowed:
            hint = difflib.get_close_matches(key, allowed, n=1)
            dym = f" (did you mean {hint[0]!r}?)" if hint else ""
            name = f"{where}.{key}" if where else key
            raise error(f"{path}: unknown key {name!r}{dym}; allowed: {', '.join(allowed)}")


def get_table(table: Mapping, key: str, where: str, path: Path, error: type[InputError],
              default: Any = None) -> dict:
    """A sub-table (dict) or ``default`` when absent."""
    value = table.get(key, default)
    if value is None:
        return {} if default is None else default
    if not isinstance(value, dict):
        raise error(f"{path}: key {_dotted(where, key)!r} must be a table, got {value!r}")
    return value


def get_list(table: Mapping, key: str, where: str, path: Path, error: type[InputError],
             default: Any = None) -> list:
    value = table.get(key, default)
    if value is None:
        return []
    if not isinstance(value, list):
        raise error(f"{path}: key {_dotted(where, key)!r} must be a list, got {value!r}")
    return value


def get_number(table: Mapping, key: str, where: str, path: Path, error: type[InputError], *,
               default: float | None = None, positive: bool = False, nonnegative: bool = False,
               integer: bool = False, minimum: float | None = None) -> float:
    """A number from ``table[key]`` with range checks; missing and no default is an error."""
    name = _dotted(where, key)
    if key not in table:
        if default is None:
            raise error(f"{path}: missing key {name!r}")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{path}: key {name!r} must be a number, got {value!r}")
    if integer and not isinstance(value, int):
        raise error(f"{path}: key {name!r} must be an integer, got {value!r}")
    if value != value:  # NaN
        raise error(f"{path}: key {name!r} must be a number, got nan")
    if positive and not value > 0:
        raise error(f"{path}: key {name!r} must be > 0, got {value!r}")
    if nonnegative and not value >= 0:
        raise error(f"{path}: key {name!r} must be >= 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise error(f"{path}: key {name!r} must be >= {minimum}, got {value!r}")
    return value


def _dotted(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key

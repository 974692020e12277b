"""Scans: one study file expanded into a collection over a grid of fixed values.

A study file with a ``[scan]`` table describes one study per point of a grid
of values of ``[model]``, ``[fixed]`` or ``[random_field]`` keys::

    [scan]
    "model.pressure" = [0.5, 1.0, 2.0]        # kPa
    "model.follower" = [true, false]          # several keys: the Cartesian grid

Each grid point is the study file with the scanned keys set to the point's
values (the ``[scan]`` table removed), validated like any study file
(:func:`lvuq.workflow.studyfile.study_from_doc`; paths stay relative to the
scan file) and named ``<name>-<key>-<value>`` for each scanned key, e.g.
``model-a-pressure-0.5`` or ``disc-mesh-lv-coarse-element-P2`` (strings that
name files by their stem). ``lvuq run SCAN.toml`` runs the studies one after
the other on one cluster into one store (:func:`lvuq.workflow.collection.run_collection`),
resumes like any study, and ends with the combined report of
:mod:`lvuq.workflow.scanreport`.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import re
from pathlib import Path
from typing import Any

from lvuq.errors import StudyFileError
from lvuq.tomlcheck import Checker, load_toml, show
from lvuq.workflow.study import Study
from lvuq.workflow.studyfile import study_from_doc

__all__ = ["SCAN_TABLES", "Scan", "ScanPoint", "expand_scan", "is_scan_file", "value_label"]

#: The tables whose keys a scan may set.
SCAN_TABLES = ("model", "fixed", "random_field")
_BAD_CHARS = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclasses.dataclass(frozen=True)
class ScanPoint:
    """One study of a scan: the study and its values of the scanned keys (dotted key -> value)."""

    study: Study
    values: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Scan:
    """An expanded scan file: base name, scanned keys (in file order) and one point per grid value."""

    path: Path
    name: str
    keys: tuple[str, ...]
    points: tuple[ScanPoint, ...]

    @property
    def studies(self) -> list[Study]:
        return [p.study for p in self.points]

    def short(self, key: str) -> str:
        """The key without its table (``model.pressure`` -> ``pressure``)."""
        return key.split(".", 1)[1]


def is_scan_file(path: str | Path) -> bool:
    """Whether ``path`` is a TOML file with a ``[scan]`` table (False for folders and other files)."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        return "scan" in load_toml(path, StudyFileError)
    except StudyFileError:
        return False


def value_label(value: Any) -> str:
    """The part of a study name that stands for one scanned value.

    >>> [value_label(v) for v in (0.5, 2.0, 10, True, "../meshes/lv-coarse.msh", "P2")]
    ['0.5', '2', '10', 'true', 'lv-coarse', 'P2']
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return format(value, "g")
    if isinstance(value, str):
        text = Path(value).stem if ("/" in value or "\\" in value or "." in Path(value).suffix) else value
        return _BAD_CHARS.sub("_", text) or "_"
    return _BAD_CHARS.sub("_", show(value)).strip("_") or "_"


def _grid(ck: Checker, doc: dict) -> dict[str, list]:
    scan = doc["scan"]
    if not isinstance(scan, dict) or not scan:
        ck.fail("scan", scan, 'must be a table of "table.key" = [values], e.g. "model.pressure" = [0.5, 2.0]')
    inputs = doc.get("inputs") or {}
    for key, values in scan.items():
        table, _, name = key.partition(".")
        if table not in SCAN_TABLES or not name or "." in name:
            ck.fail(f'scan."{key}"', values, f"a key of one of the tables {', '.join(SCAN_TABLES)}, "
                                              'written "table.key" (e.g. "model.pressure")')
        if not isinstance(values, list) or not values:
            ck.fail(f'scan."{key}"', values, "must be a non-empty list of values")
        if len({repr(v) for v in values}) != len(values):
            ck.fail(f'scan."{key}"', values, "lists a value twice")
        if table == "fixed" and isinstance(inputs, dict) and name in inputs:
            ck.fail(f'scan."{key}"', values, f"{name!r} is an uncertain input ([inputs.{name}]); "
                                              "a scan fixes it at each value: remove its [inputs] table")
    return dict(scan)


def expand_scan(path: str | Path) -> Scan:
    """Read a scan file and return its studies, one per grid point (file order, last key fastest).

    Raises
    ------
    StudyFileError
        One line naming the file, the key and the value: a bad ``[scan]``
        table, or a grid point that is not a valid study (the point is named).
    """
    path = Path(path).resolve()
    doc = load_toml(path, StudyFileError)
    ck = Checker(path, StudyFileError)
    if "scan" not in doc:
        raise StudyFileError(f"{path}: scan = <missing>: a scan file needs a [scan] table")
    grid = _grid(ck, doc)
    study_t = doc.get("study") if isinstance(doc.get("study"), dict) else {}
    base_name = study_t.get("name")
    if not isinstance(base_name, str) or not base_name:
        ck.fail("study.name", base_name if base_name is not None else "<missing>",
                "a scan needs the base name of its studies (each is <name>-<key>-<value>)")
    keys = tuple(grid)
    points, names = [], {}
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = dict(zip(keys, combo))
        point = copy.deepcopy({k: v for k, v in doc.items() if k != "scan"})
        label = "-".join(f"{k.split('.', 1)[1]}-{value_label(v)}" for k, v in values.items())
        for key, v in values.items():
            table, _, name = key.partition(".")
            point.setdefault(table, {})[name] = v
        point["study"] = dict(study_t, name=f"{base_name}-{label}")
        try:
            study = study_from_doc(point, path)
        except StudyFileError as exc:
            raise StudyFileError(f"{exc} (scan point {label})") from None
        if study.name in names:
            ck.fail(f'scan."{keys[0]}"', grid[keys[0]],
                    f"two points are both named {study.name!r}; use values with distinct labels")
        names[study.name] = values
        points.append(ScanPoint(study, values))
    return Scan(path=path, name=base_name, keys=keys, points=tuple(points))

"""The root's consolidated metadata, written by lvuq's own walk of the study that changed.

Zarr's ``consolidate_metadata`` walks every node of the store through its
asynchronous storage layer and rewrites the root's ``zarr.json`` with all
their metadata. In a store of many studies each of the driver's metadata
changes (a run begun or ended, a compaction, the surrogates) cost a walk of
all of them: 0.3-0.9 s in the paper workflow's store of nine studies (309
nodes), several times per study.

:func:`update_study` does what that walk would do, reading the nodes'
``zarr.json`` files directly (the same 309 nodes: 10-35 ms). Where the root
holds consolidated metadata already, only the entries of the study that
changed (its group and everything below it) are replaced; the other
studies' entries stay as they are, since lvuq consolidates after every
change of a study's metadata. Where it has none (a new store, or one whose
compaction removed it), every node of the store is read. An entry is the
node's ``zarr.json`` as Zarr wrote it; a group's entry also carries an empty
inline ``consolidated_metadata``, as in Zarr's own (``tests/test_consolidation.py``
compares the two on real stores). Like Zarr's walk, it descends into
groups, never into arrays, and passes over folders that are no nodes.

It declines (returns False; the caller then runs Zarr's walk, which reports
what is wrong) where a ``zarr.json`` does not parse, and where another
process rewrote the root while this one read the nodes.
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

from lvuq.sweep.chunkfiles import TEMPORARY_FOLDER

__all__ = ["rewrite_root", "store_entries", "study_entries", "update_study"]

# the temporary folders of lvuq's atomic writes (a lease's next generation; files are never nodes)
_TEMPORARY = re.compile(TEMPORARY_FOLDER + r"\Z")


def _empty() -> dict:
    """The consolidated metadata Zarr gives every group below the root in the root's document."""
    return {"kind": "inline", "must_understand": False, "metadata": {}}


def _node(folder: str) -> dict | None:
    """The parsed ``zarr.json`` of a folder; None if it has none (not a node); ValueError if it does not parse."""
    try:
        with open(os.path.join(folder, "zarr.json"), "rb") as f:
            doc = json.loads(f.read())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{folder}/zarr.json: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("node_type") not in ("group", "array"):
        raise ValueError(f"{folder}/zarr.json: not a Zarr v3 node")
    return doc


def study_entries(store_path: str | Path, study: str) -> dict[str, dict]:
    """The consolidated entries of ``study``'s nodes: ``{path from the root: metadata}``, the study's group
    first, then depth first, children in name order (empty if the study has no group); as Zarr's walk finds
    them, it descends into groups, never into arrays. ValueError for a node whose ``zarr.json`` does not parse."""
    out: dict[str, dict] = {}

    def visit(key: str, folder: str) -> None:
        doc = _node(folder)
        if doc is None:
            return
        if doc["node_type"] == "group":  # its own consolidated metadata if it has some, as Zarr keeps it
            own = doc.pop("consolidated_metadata", None)
            doc = {"attributes": doc.pop("attributes", {}), **doc,
                   "consolidated_metadata": own if isinstance(own, dict) else _empty()}
        out[key] = doc
        if doc["node_type"] != "group":
            return
        try:
            names = sorted(e.name for e in os.scandir(folder) if e.is_dir() and not _TEMPORARY.match(e.name))
        except FileNotFoundError:  # removed meanwhile
            return
        for name in names:
            visit(f"{key}/{name}", os.path.join(folder, name))

    visit(study, os.path.join(str(store_path), study))
    return out


def store_entries(store_path: str | Path) -> dict[str, dict]:
    """The consolidated entries of every node below the root (:func:`study_entries` of each child, in name
    order). ValueError for a node whose ``zarr.json`` does not parse."""
    out: dict[str, dict] = {}
    for name in sorted(e.name for e in os.scandir(store_path) if e.is_dir() and not _TEMPORARY.match(e.name)):
        out.update(study_entries(store_path, name))
    return out


def update_study(store_path: str | Path, study: str) -> bool:
    """Write the root's consolidated metadata after a change of ``study`` (the module's docstring): its
    entries replaced, or every node's where the root has none; True if written, False where Zarr's walk
    must do it (the caller then runs it)."""
    root = Path(store_path) / "zarr.json"
    try:
        before = root.read_bytes()
        doc = json.loads(before)
        if not isinstance(doc, dict):
            return False
        consolidated = doc.get("consolidated_metadata")
        if isinstance(consolidated, dict) and isinstance(consolidated.get("metadata"), dict):
            prefix = study + "/"
            metadata = {k: v for k, v in consolidated["metadata"].items()
                        if k != study and not k.startswith(prefix)}
            metadata.update(study_entries(store_path, study))
        else:
            consolidated, metadata = _empty(), store_entries(store_path)
    except (OSError, ValueError):
        return False
    # depth first, siblings together: Zarr rebuilds the tree from the flat keys by grouping neighbours
    consolidated["metadata"] = dict(sorted(metadata.items(), key=lambda kv: kv[0].split("/")))
    doc["consolidated_metadata"] = consolidated
    return rewrite_root(store_path, doc, unless_changed_from=before)


def rewrite_root(store_path: str | Path, doc: dict, unless_changed_from: bytes | None = None) -> bool:
    """Replace the root's ``zarr.json`` by ``doc`` atomically (a temporary file renamed over it); with
    ``unless_changed_from``, only if the root still holds those bytes just before the replace (False if
    another process rewrote it meanwhile, or it cannot be read). True if written."""
    root = Path(store_path) / "zarr.json"
    tmp = root.with_name(f".zarr.json.{os.getpid()}.{time.time_ns()}.partial")
    try:
        tmp.write_text(json.dumps(doc))  # no indent: indented JSON takes the pure-Python encoder
        if unless_changed_from is not None:
            try:
                if root.read_bytes() != unless_changed_from:
                    return False
            except OSError:
                return False
        os.replace(tmp, root)
    finally:
        tmp.unlink(missing_ok=True)
    return True

"""The root's consolidated metadata written by lvuq's own walk (:mod:`lvuq.sweep.consolidation`) equals
Zarr's, study by study, on real stores; only the changed study's nodes are read."""

from __future__ import annotations

import json
import shutil
import warnings

import pytest
import zarr
from helpers import ishigami_y, make_store, write_study
from zarr.storage import LocalStore

from lvuq.sweep import consolidation
from lvuq.sweep import store as st
from lvuq.sweep.delete import delete_study
from lvuq.workflow.run import run_study

INPUTS = [{"name": f"x{i}", "distribution": "uniform", "lower": -3.14159, "upper": 3.14159} for i in (1, 2, 3)]
DESIGN = "orders = [1, 2]\noversampling = [1, 2]\nvalidation = 4\nqmc = {qmc}"


def _consolidated(store) -> dict:
    return json.loads((store / "zarr.json").read_text())["consolidated_metadata"]


def _zarrs(store, tmp_path) -> dict:
    """Zarr's own consolidated metadata of a copy of ``store``."""
    copy = tmp_path / f"zarr-copy-{len(list(tmp_path.iterdir()))}.zarr"
    shutil.copytree(store, copy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        zarr.consolidate_metadata(LocalStore(copy), zarr_format=3)
    return _consolidated(copy)


def _opens_quietly(store, study):
    import xarray as xr

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a stale or missing consolidation warns (or raises a KeyError)
        return xr.open_zarr(str(store), group=study)


def test_equal_to_zarrs_through_runs_extension_surrogates_and_deletion(tmp_path, cluster_address):
    store = tmp_path / "st.zarr"
    run_study(write_study(tmp_path / "a", name="a", design=DESIGN.format(qmc=6), model_opts="fail_if = { x3 = 2.5 }"),
              store=store, scheduler=cluster_address)  # analysis: the surrogates' groups and arrays too
    run_study(write_study(tmp_path / "b", name="b", design=DESIGN.format(qmc=6)), store=store,
              scheduler=cluster_address, analysis=False)
    assert _consolidated(store) == _zarrs(store, tmp_path)
    assert {"a", "a/surrogates", "a/status", "b", "b/status"} <= set(_consolidated(store)["metadata"])
    # b extended: its arrays grow, a new run record; a's entries are not read again
    read = []
    real = consolidation.study_entries
    consolidation.study_entries = lambda path, study: read.append(study) or real(path, study)
    try:
        run_study(write_study(tmp_path / "b2", name="b", design=DESIGN.format(qmc=10)), store=store,
                  scheduler=cluster_address, analysis=False)
    finally:
        consolidation.study_entries = real
    # b's nodes read at each of its consolidations; a's only where the compaction had removed them all
    assert 0 < read.count("a") < read.count("b")
    assert _consolidated(store) == _zarrs(store, tmp_path)
    assert _consolidated(store)["metadata"]["b/status"]["shape"] == [34]
    for study, n in (("a", 30), ("b", 34)):
        assert _opens_quietly(store, study).sizes["sample"] == n
    delete_study(store, "b")
    assert not any(k == "b" or k.startswith("b/") for k in _consolidated(store)["metadata"])
    assert _consolidated(store) == _zarrs(store, tmp_path)
    assert _opens_quietly(store, "a").sizes["sample"] == 30


def _two_studies(tmp_path):
    store = tmp_path / "s.zarr"
    for name in ("a", "b"):
        make_store(store, name, INPUTS, ishigami_y, orders=(1,), oversampling=(2,), validation=3, qmc=4)
    st.consolidate(store, "b")
    return store


def test_only_the_changed_study_is_read_and_zarr_does_not_walk(tmp_path, monkeypatch):
    store = _two_studies(tmp_path)
    g = st.open_study(store, "a", "r+")
    g.attrs["note"] = "changed"
    read = []
    real = consolidation.study_entries
    monkeypatch.setattr(consolidation, "study_entries", lambda path, study: read.append(study) or real(path, study))
    monkeypatch.setattr(zarr, "consolidate_metadata", lambda *a, **k: pytest.fail("Zarr walked the store"))
    st.consolidate(store, "a")
    assert read == ["a"]
    assert _consolidated(store)["metadata"]["a"]["attributes"]["note"] == "changed"
    monkeypatch.undo()
    assert _consolidated(store) == _zarrs(store, tmp_path)


def test_a_root_without_consolidated_metadata_gets_every_nodes_entries(tmp_path):
    store = _two_studies(tmp_path)
    expected = _consolidated(store)
    st.drop_consolidated(store)
    assert "consolidated_metadata" not in json.loads((store / "zarr.json").read_text())
    assert consolidation.update_study(store, "a")
    assert _consolidated(store) == expected == _zarrs(store, tmp_path)
    # the keys in depth-first order, siblings together: what Zarr needs to rebuild the tree
    keys = list(_consolidated(store)["metadata"])
    assert keys == sorted(keys, key=lambda k: k.split("/"))


def test_declines_for_a_node_that_does_not_parse_or_a_root_rewritten_meanwhile(tmp_path, monkeypatch):
    store = _two_studies(tmp_path)
    before = (store / "zarr.json").read_bytes()
    node = store / "a" / "x" / "zarr.json"
    text = node.read_text()
    node.write_text("{not json")
    assert not consolidation.update_study(store, "a")
    assert (store / "zarr.json").read_bytes() == before
    assert consolidation.update_study(store, "b")  # b's nodes alone are read: a's broken file is not
    node.write_text(text)

    real = consolidation.study_entries

    def another_driver_writes(path, study):
        out = real(path, study)
        doc = json.loads((store / "zarr.json").read_text())
        doc["attributes"]["written_meanwhile"] = True
        (store / "zarr.json").write_text(json.dumps(doc))
        return out

    monkeypatch.setattr(consolidation, "study_entries", another_driver_writes)
    assert not consolidation.update_study(store, "a")
    assert json.loads((store / "zarr.json").read_text())["attributes"]["written_meanwhile"]  # not overwritten
    st.consolidate(store, "a")  # declined, then Zarr's walk: the same result
    monkeypatch.undo()
    assert not list(store.glob(".zarr.json.*.partial"))
    assert _consolidated(store) == _zarrs(store, tmp_path)

"""The Zarr store: layout, worker writes, spec-change refusal, extension."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from helpers import write_study

from lvuq.errors import StoreError
from lvuq.sweep import store as st
from lvuq.sweep.attachments import has_kl, read_kl, write_kl
from lvuq.workflow.run import prepare
from lvuq.workflow.design import design_rows
from lvuq.workflow.studyfile import load_study

DESIGN = "orders = [1]\noversampling = [2]\nvalidation = 2\nqmc = 3"


def _study(tmp_path, sub="s", **kw):
    kw.setdefault("design", DESIGN)
    return load_study(write_study(tmp_path / sub, **kw))


def test_created_layout(tmp_path):
    s = _study(tmp_path)
    store = tmp_path / "st.zarr"
    attrs = prepare(store, s)
    assert attrs["spec_hash"] == s.spec_hash() and attrs["n_samples"] == 8 + 2 + 3
    assert attrs["design"]["counts"] == {"collocation": 8, "validation": 2, "qmc": 3}
    assert attrs["inputs"] == list(map(dict, s.inputs)) and attrs["qois"] == ["y"]
    json.dumps(attrs)  # JSON-able, no pickles
    g = zarr.open_group(store=zarr.storage.LocalStore(store), mode="r", path="ish")
    assert g["x"].metadata.dimension_names == ("sample", "input")
    assert g["y"].metadata.dimension_names == ("sample", "qoi")
    for name in ("status", "error", "wall_time", "newton_iterations", "attempts", "role", "role_index"):
        assert g[name].metadata.dimension_names == ("sample",) and g[name].chunks == (1,)
    assert g["x"].chunks == (1, 3) and g["y"].chunks == (1, 1)
    assert g["status"].attrs["flag_meanings"] == "pending running ok failed"
    rows = design_rows(s)
    a = st.read_arrays(store, "ish")
    assert np.array_equal(a["x"], rows.x) and np.array_equal(a["role"], rows.role)
    assert np.all(a["status"] == st.PENDING) and np.all(np.isnan(a["y"]))
    assert st.list_studies(store) == ["ish"]
    # xarray sees the labelled dataset
    import xarray as xr

    ds = xr.open_zarr(str(store), group="ish", consolidated=False)
    assert ds["x"].dims == ("sample", "input") and list(ds["input"].values) == ["x1", "x2", "x3"]


def test_worker_writes_only_its_own_chunks(tmp_path):
    s = _study(tmp_path)
    store = tmp_path / "st.zarr"
    prepare(store, s)
    before = {p.relative_to(store) for p in store.rglob("*") if p.is_file()}
    st.mark_running(store, "ish", 5, 13)
    assert st.read_status(store, "ish")[5] == st.RUNNING
    st.write_sample_result(store, "ish", 5, 13, y=[1.25], ok=True, wall_time=0.5, newton_iterations=7)
    st.write_sample_result(store, "ish", 6, 13, y=[np.nan], ok=False, error="did not converge", attempts=2)
    after = {p.relative_to(store) for p in store.rglob("*") if p.is_file()}
    new = after - before
    assert new and all(p.parts[-1] in ("5", "6", "0") for p in new), new
    assert all(p.parts[2] == "c" and p.parts[3] in ("5", "6") for p in new), new
    a = st.read_arrays(store, "ish")
    assert a["status"].tolist() == [0] * 5 + [st.OK, st.FAILED] + [0] * 6
    assert a["y"][5, 0] == 1.25 and a["newton_iterations"][5] == 7 and a["wall_time"][5] == 0.5
    assert a["error"][6] == "did not converge" and a["attempts"][6] == 2 and a["error"][5] == ""
    with pytest.raises(StoreError, match="expected 99"):
        st.write_sample_result(store, "ish", 1, 99, y=[0.0], ok=True)


def test_changed_study_is_refused_and_extension_accepted(tmp_path):
    store = tmp_path / "st.zarr"
    s = _study(tmp_path, "a")
    prepare(store, s)
    st.write_sample_result(store, "ish", 0, 13, y=[3.0], ok=True)
    old = st.read_arrays(store, "ish")
    changed = _study(tmp_path, "b", model_opts="a = 5.0")
    with pytest.raises(StoreError) as exc:
        prepare(store, changed)
    msg = str(exc.value)
    assert "\n" not in msg and "model.a" in msg and "extending" in msg
    shrunk = _study(tmp_path, "c", design="orders = [1]\noversampling = [2]\nvalidation = 1\nqmc = 3")
    with pytest.raises(StoreError, match="design.validation asks for 1"):
        prepare(store, shrunk)
    grown = _study(tmp_path, "d", design="orders = [1, 2]\noversampling = [2]\nvalidation = 4\nqmc = 3")
    attrs = prepare(store, grown)
    assert attrs["n_samples"] == 20 + 4 + 3 and attrs["design"]["orders"] == [1, 2]
    new = st.read_arrays(store, "ish")
    for k in ("x", "role", "role_index", "status"):
        assert np.array_equal(new[k][:13], old[k]), k
    assert new["y"][0, 0] == 3.0
    assert new["role"][13:].tolist() == [0] * 12 + [1] * 2
    assert new["role_index"][13:].tolist() == list(range(8, 20)) + [2, 3]
    assert np.all(new["status"][13:] == st.PENDING)
    # running the same (grown) study again changes nothing
    assert prepare(store, grown)["n_samples"] == 27


def test_interrupted_creation_is_redone(tmp_path):
    store = tmp_path / "st.zarr"
    root = zarr.open_group(store=zarr.storage.LocalStore(store), mode="a")
    root.create_group("ish").create_array("x", shape=(2,), dtype="float64")  # no spec_hash: incomplete
    attrs = prepare(store, _study(tmp_path))
    assert attrs["n_samples"] == 13


def test_missing_store_and_study(tmp_path):
    with pytest.raises(StoreError, match="not a lvuq store"):
        st.read_status(tmp_path / "none.zarr", "x")
    store = tmp_path / "st.zarr"
    prepare(store, _study(tmp_path))
    with pytest.raises(StoreError, match="studies in this store: ish"):
        st.read_status(store, "other")
    (tmp_path / "plain").mkdir()
    with pytest.raises(StoreError, match="not a Zarr store"):
        prepare(tmp_path / "plain", _study(tmp_path))


def test_kl_roundtrip(tmp_path):
    store = tmp_path / "st.zarr"
    prepare(store, _study(tmp_path))
    ev = np.array([3.0, 2.0, 0.5, 0.1])  # all computed eigenvalues; 3 modes kept
    modes = np.arange(30.0).reshape(10, 3)
    write_kl(store, "ish", ev, modes, {"sigma": 0.1, "length": 3.0})
    assert has_kl(store, "ish")
    e, m, attrs = read_kl(str(store), "ish")
    assert np.array_equal(e, ev) and np.array_equal(m, modes) and attrs["n_kl"] == 3
    assert Path(store, "ish", "kl", "modes", "zarr.json").is_file()


@pytest.mark.parametrize("dtype, fill, values", [
    ("float64", np.nan, [[1.5, -2.0], [np.nan, 3.25], [7.0, 8.0]]),
    ("int8", 0, [2, 3, 1]), ("int32", -1, [5, -1, 9]), ("int64", -1, [1 << 40, 2, 3]),
    (str, "", ["", "did not converge: ü", "x" * 300]),
])
@pytest.mark.parametrize("block", [1, 4])
def test_direct_chunk_files_are_what_zarr_writes(tmp_path, dtype, fill, values, block):
    """The workers' direct chunk-file writes (ChunkFiles) give the bytes Zarr writes and read back the same."""
    from zarr.storage import LocalStore

    values = np.asarray(values, dtype=object if dtype is str else dtype)
    n = 10
    shape = (n,) + values.shape[1:]
    chunks = (block,) + values.shape[1:]
    stores = {}
    for who in ("zarr", "direct"):
        g = zarr.open_group(store=LocalStore(tmp_path / f"{who}.zarr"), mode="w", zarr_format=3)
        stores[who] = g.create_array("a", shape=shape, chunks=chunks, dtype=dtype, fill_value=fill,
                                     dimension_names=["sample"] + ["q"] * (len(shape) - 1))
    direct = st.ChunkFiles.of(tmp_path / "direct.zarr" / "a")
    assert direct is not None
    for lo in range(0, n, block):  # whole blocks, the last one short (10 = 2 * 4 + 2)
        hi = min(lo + block, n)
        rows = np.take(values, np.arange(lo, hi), axis=0, mode="wrap")
        if lo == 4:
            rows[...] = fill  # a block of fill values: no file, as with Zarr
        stores["zarr"][lo:hi] = rows
        direct[lo:hi] = rows
    files = {who: {p.relative_to(tmp_path / f"{who}.zarr"): p.read_bytes()
                   for p in (tmp_path / f"{who}.zarr" / "a" / "c").rglob("*") if p.is_file()}
             for who in stores}
    assert files["direct"] == files["zarr"] and files["zarr"]
    want = stores["zarr"][...]
    for got in (direct[:], zarr.open_array(LocalStore(tmp_path / "direct.zarr"), path="a")[...], direct[3:9]):
        ref = want[:len(got)] if got.shape[0] == n else want[3:9]
        assert np.array_equal(np.asarray(got).astype(object) if dtype is str else got,
                              ref.astype(object) if dtype is str else ref, equal_nan=dtype is not str)


def test_direct_chunk_files_only_for_the_live_layout(tmp_path):
    from zarr.storage import LocalStore

    g = zarr.open_group(store=LocalStore(tmp_path / "s.zarr"), mode="w", zarr_format=3)
    g.create_array("sharded", shape=(8,), chunks=(2,), shards=(4,), dtype="int8", fill_value=0)
    g.create_array("big_endian", shape=(8,), chunks=(2,), dtype="float64", fill_value=0.0,
                   serializer=zarr.codecs.BytesCodec(endian="big"))
    g.create_array("v2_keys", shape=(8,), chunks=(2,), dtype="int8", fill_value=0,
                   chunk_key_encoding={"name": "v2", "separator": "."})
    g.create_array("blosc", shape=(8,), chunks=(2,), dtype="int8", fill_value=0,
                   compressors=zarr.codecs.BloscCodec())
    for name in ("sharded", "big_endian", "v2_keys", "blosc"):
        assert st.ChunkFiles.of(tmp_path / "s.zarr" / name) is None, name


def test_an_unknown_array_is_named_not_taken_for_a_compaction(tmp_path):
    store = tmp_path / "st.zarr"
    prepare(store, _study(tmp_path))
    with pytest.raises(StoreError, match=r"no per-sample array 'started_at'.*finished_at"):
        st.read_arrays(store, "ish", ["status", "started_at"])
    assert st.read_arrays(store, "ish", ["sample", "x", "worker"])["x"].shape == (13, 3)


def test_attributes_are_updated_in_one_write_of_the_metadata(tmp_path, monkeypatch):
    g = zarr.open_group(tmp_path / "s.zarr", mode="w")
    g.update_attributes({"kept": 1})
    writes = []
    original = zarr.Group.update_attributes
    monkeypatch.setattr(zarr.Group, "update_attributes", lambda self, new: writes.append(dict(new)) or original(self, new))
    st.update_attrs(g, {"a": 1, "b": [2, 3], "c": {"d": 4}})
    assert len(writes) == 1  # zarr's g.attrs.update would write once per key
    assert dict(zarr.open_group(tmp_path / "s.zarr", mode="r").attrs) == {"kept": 1, "a": 1, "b": [2, 3], "c": {"d": 4}}


def test_lvuqs_temporary_files_caught_by_a_consolidation_are_not_reported_and_other_objects_are(tmp_path):
    """Zarr's walk of a store (a first consolidation, any listing of a group) may meet the temporary file
    of an atomic write or a lease's ``tmp-`` folder: no warning, even with another thread's filters restored
    meanwhile (fresh process, warnings as errors); an unknown file of the user's is still reported."""
    import subprocess
    import sys

    store = tmp_path / "s.zarr"
    code = f"""
import os, uuid, warnings
import zarr
from lvuq.sweep import store as st
root = zarr.open_group({str(store)!r}, mode="w", zarr_format=3)
root.create_group("a").attrs["spec_hash"] = "x"
open(os.path.join({str(store)!r}, f".zarr.json.{{os.getpid()}}.{{uuid.uuid4().hex}}.partial"), "w").close()
tmp = os.path.join({str(store)!r}, "a", f"tmp-{{uuid.uuid4().hex}}")
os.mkdir(tmp)
open(os.path.join(tmp, f".zarr.json.{{uuid.uuid4().hex}}.partial"), "w").close()
other = warnings.catch_warnings()
other.__enter__()
real = zarr.consolidate_metadata
def consolidate(*a, **k):
    other.__exit__(None, None, None)  # another thread's block left during the consolidation
    return real(*a, **k)
zarr.consolidate_metadata = consolidate
st._consolidate_all(st.Path({str(store)!r}), "a")  # Zarr's walk (lvuq's own reads zarr.json files only)
print("clean")
open(os.path.join({str(store)!r}, "a", "notes.txt"), "w").close()
st._consolidate_all(st.Path({str(store)!r}), "a")  # Zarr's walk: lvuq's own passes over unknown files
"""
    out = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "clean", out.stderr
    assert out.returncode != 0 and "Object at notes.txt is not recognized" in out.stderr


def test_zarrs_note_on_consolidating_is_not_shown_when_another_thread_resets_the_warning_filters(tmp_path):
    """``warnings.catch_warnings`` is not thread-safe: another thread leaving one while the store is
    consolidated restores filters without the one ``consolidate`` set. Simulated in a fresh process
    (the command line's filters, not pytest's): the other thread's block ends inside the consolidation."""
    import subprocess
    import sys

    code = f"""
import warnings
import zarr
from lvuq.sweep import store as st
root = zarr.open_group({str(tmp_path / 's.zarr')!r}, mode="w", zarr_format=3)
root.create_group("a").attrs["spec_hash"] = "x"
other = warnings.catch_warnings()
other.__enter__()  # another thread's block, entered before the consolidation
real = zarr.consolidate_metadata
def consolidate(*a, **k):
    other.__exit__(None, None, None)  # ... and left during it: the filters as they were before both
    return real(*a, **k)
zarr.consolidate_metadata = consolidate
st._consolidate_all(st.Path({str(tmp_path / 's.zarr')!r}), "a")  # Zarr's walk, where lvuq's own declines
"""
    out = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "Consolidated metadata" not in out.stderr

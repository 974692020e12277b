"""Sharded arrays read and written by lvuq itself (ShardFiles): byte for byte what Zarr writes and reads."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr
from helpers import write_study
from zarr.codecs import ZstdCodec

from lvuq.sweep import compact as cp
from lvuq.sweep import store as st
from lvuq.sweep.shardfiles import ShardFiles
from lvuq.workflow.run import run_study

#: the compacted layout and the live layout of the driver's arrays (blocks of 8 in shards of 1024 samples)
LAYOUTS = {
    "compacted": lambda rest: dict(chunks=(4096,) + rest, shards=(65536,) + rest,
                                   chunk_key_encoding={"name": "v2", "separator": "."}),
    "live": lambda rest: dict(chunks=(8,) + rest, shards=(1024,) + rest,
                              chunk_key_encoding={"name": "default", "separator": "/"}),
}


def _data(kind: str, n: int, rng) -> tuple:
    """(values, dtype, fill value, compressed): with runs of fill values long enough to leave chunks unstored."""
    if kind == "float":
        v = rng.normal(size=n)
        v[5:4200] = np.nan
        return v, "float64", np.nan, True
    if kind == "int8":
        return rng.integers(0, 3, size=n).astype("i1"), "int8", 0, False
    if kind == "columns":
        v = rng.normal(size=(n, 3))
        v[: min(n, 9000) // 2] = np.nan
        return v, "float64", np.nan, True
    return np.array([f"s{i % 7}" if i % 3 and i > 4500 else "" for i in range(n)], dtype=object), str, "", True


def _files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("kind,n", [("float", 1), ("float", 20), ("float", 4097), ("float", 70000), ("int8", 20),
                                    ("columns", 20), ("columns", 70000), ("string", 20), ("string", 9000)])
def test_shard_files_are_zarrs_bytes(tmp_path, kind, n, layout):
    values, dtype, fill, compressed = _data(kind, n, np.random.default_rng(n))
    g = zarr.open_group(str(tmp_path / "s.zarr"), mode="w")
    opts = dict(shape=values.shape, dtype=dtype, fill_value=fill, compressors=ZstdCodec(level=0) if compressed else None,
                **LAYOUTS[layout](values.shape[1:]))
    g.create_array("by_zarr", **opts)[...] = values
    g.create_array("by_lvuq", **opts)
    ShardFiles.of(tmp_path / "s.zarr" / "by_lvuq").write_all(values)
    assert _files(tmp_path / "s.zarr" / "by_lvuq") == _files(tmp_path / "s.zarr" / "by_zarr")
    for name in ("by_zarr", "by_lvuq"):  # each read both ways, whole and in part
        direct = ShardFiles.of(tmp_path / "s.zarr" / name)
        for got in (direct[:], np.asarray(g[name][...])):
            assert list(got.ravel()) == list(values.ravel()) if kind == "string" else \
                np.array_equal(got, values, equal_nan=True)
        part = slice(3, max(3, n - 2))
        assert list(direct[part].ravel()) == list(values[part].ravel()) if kind == "string" else \
            np.array_equal(direct[part], values[part], equal_nan=True)
    ShardFiles.of(tmp_path / "s.zarr" / "by_lvuq").write_all(np.full(values.shape, fill, dtype=values.dtype))
    assert _files(tmp_path / "s.zarr" / "by_lvuq") == {"zarr.json": (tmp_path / "s.zarr" / "by_lvuq" / "zarr.json")
                                                        .read_bytes()}  # fill values only: no shard file


def test_other_layouts_are_left_to_zarr(tmp_path):
    g = zarr.open_group(str(tmp_path / "s.zarr"), mode="w")
    g.create_array("live_worker", shape=(20,), dtype="float64", chunks=(4,))  # ChunkFiles' layout
    g.create_array("columns_split", shape=(20, 4), dtype="float64", chunks=(8, 2), shards=(16, 4))
    g.create_array("index_first", shape=(20,), dtype="float64", chunks=(4,), shards=(16,),
                   serializer=zarr.codecs.ShardingCodec(chunk_shape=(4,), index_location="start"))
    g.create_array("three_d", shape=(20, 2, 2), dtype="float64", chunks=(4, 2, 2), shards=(16, 2, 2))
    for name in ("live_worker", "columns_split", "index_first", "three_d"):
        assert ShardFiles.of(tmp_path / "s.zarr" / name) is None, name
    assert ShardFiles.of(tmp_path / "s.zarr" / "live_worker") is None and st.direct_files(
        tmp_path / "s.zarr" / "live_worker") is not None


def test_a_damaged_shard_index_is_refused(tmp_path):
    g = zarr.open_group(str(tmp_path / "s.zarr"), mode="w")
    g.create_array("a", shape=(20,), dtype="float64", **LAYOUTS["compacted"](()))[...] = np.arange(20.0)
    shard = tmp_path / "s.zarr" / "a" / "0"
    data = bytearray(shard.read_bytes())
    data[-10] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"a/0: the shard's index does not match its checksum"):
        ShardFiles.of(tmp_path / "s.zarr" / "a")[:]


@pytest.fixture(scope="module")
def finished(tmp_path_factory, cluster_address):
    """A finished study run on the real cluster: failures (error strings), blocks of 4 samples."""
    tmp = tmp_path_factory.mktemp("shards")
    p = write_study(tmp, name="s", design="orders = [3]\noversampling = [2]\nvalidation = 10\nqmc = 30\nbatch = 4",
                    model_opts="fail_if = { x1 = 2.9 }")
    out = run_study(p, store=tmp / "st.zarr", scheduler=cluster_address, analysis=False)
    assert out["counts"]["failed"] > 0 and out["compaction"]["layout"] == "compacted"
    return tmp / "st.zarr"


def _study_files(store: Path) -> dict[str, bytes]:
    return {k: v for k, v in _files(store / "s").items() if not k.startswith("_lease")}


def test_compaction_and_expansion_write_what_zarr_writes(finished, tmp_path, monkeypatch):
    """lvuq's own zarr.json and shard files equal those of the same rewrite through Zarr, both ways."""
    ours, zarrs = tmp_path / "ours.zarr", tmp_path / "zarrs.zarr"
    shutil.copytree(finished, ours)
    shutil.copytree(finished, zarrs)
    before = st.read_arrays(finished, "s", list(st.SAMPLE_ARRAYS))
    cp.expand_study(ours, "s")
    with monkeypatch.context() as m:
        m.setattr(st, "direct_files", lambda path: None)  # every read and write through Zarr
        cp.expand_study(zarrs, "s")
        assert _study_files(ours) == _study_files(zarrs)
        cp.compact_study(zarrs, "s")
    cp.compact_study(ours, "s")
    assert _study_files(ours) == _study_files(zarrs) == _study_files(finished)
    after = st.read_arrays(ours, "s", list(st.SAMPLE_ARRAYS))
    for name, values in before.items():
        assert list(np.asarray(after[name]).ravel()) == list(np.asarray(values).ravel()) if \
            np.asarray(values).dtype.kind in "OUT" else np.array_equal(after[name], values, equal_nan=True), name
    def consolidated(store: Path) -> dict:  # the leases (each rewrite's own) aside
        entries = json.loads((store / "zarr.json").read_text())["consolidated_metadata"]["metadata"]
        return {k: v for k, v in entries.items() if not k.startswith("s/_lease")}

    assert consolidated(ours) == consolidated(zarrs) and len(consolidated(ours)) > len(st.SAMPLE_ARRAYS)

"""Direct reads and writes of the sharded per-sample arrays: compacted studies and the driver's live arrays.

Zarr v3's ``sharding_indexed`` codec stores many inner chunks in one file
(a shard): their encoded bytes one after the other, then an index of
``(offset, length)`` pairs, one per inner chunk (``2**64 - 1`` twice for a
chunk that holds only the fill value and is not stored), as little-endian
``uint64`` followed by its CRC-32C. lvuq's sharded arrays are all of one
simple kind: chunked along ``sample`` only (a 2-D array's chunks span its
columns), inner chunks encoded as the live chunk files are
(:class:`lvuq.sweep.chunkfiles.ChunkCodec`), index at the end. For them
:class:`ShardFiles` reads and writes the shard files itself, in the calling
thread, byte for byte what Zarr writes (``tests/test_shardfiles.py``
compares them): a 20-sample study's compaction and its analysis' reads no
longer wait for Zarr's event loop once per array. :meth:`ShardFiles.of`
returns None for any other layout; the caller then goes through Zarr.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from lvuq.sweep.chunkfiles import ChunkCodec, store_file

__all__ = ["INDEX_CODECS", "ShardFiles"]

_EMPTY = np.uint64(2**64 - 1)
#: the codecs of a shard's index, the only ones lvuq reads and writes (Zarr's default)
INDEX_CODECS = [{"name": "bytes", "configuration": {"endian": "little"}}, {"name": "crc32c"}]


def _crc32c(data: bytes) -> bytes:
    import google_crc32c  # Zarr's own checksum of the shard index

    return np.array(google_crc32c.value(data), "<u4").tobytes()


class ShardFiles:
    """Direct whole-array reads and writes of one sharded per-sample array (the module's docstring)."""

    def __init__(self, path: Path, meta: dict, sharding: dict):
        self.path, self.shape = path, tuple(meta["shape"])
        self.shard = int(meta["chunk_grid"]["configuration"]["chunk_shape"][0])
        self.block = int(sharding["chunk_shape"][0])
        self.per_shard = self.shard // self.block
        self.codec = ChunkCodec(meta, sharding["codecs"], (self.block,) + self.shape[1:])
        encoding = meta["chunk_key_encoding"]
        sep = encoding.get("configuration", {}).get("separator", "/" if encoding["name"] == "default" else ".")
        prefix = "c" + sep if encoding["name"] == "default" else ""
        tail = sep + "0" if len(self.shape) == 2 else ""
        self._key = lambda s: os.path.join(os.fspath(path), *f"{prefix}{s}{tail}".split("/"))

    @classmethod
    def of(cls, path: Path, meta: dict | None = None) -> "ShardFiles | None":
        """The direct I/O of the array at ``path`` (``meta``: its ``zarr.json``, read if not given) if it is
        sharded as described above, else None."""
        meta = json.loads((path / "zarr.json").read_text()) if meta is None else meta
        codecs, grid, shape = meta.get("codecs", []), meta.get("chunk_grid", {}), meta.get("shape", [])
        if not (len(codecs) == 1 and codecs[0].get("name") == "sharding_indexed" and grid.get("name") == "regular"
                and len(shape) in (1, 2) and not meta.get("storage_transformers")):
            return None
        sharding = codecs[0].get("configuration", {})
        outer, inner = grid["configuration"]["chunk_shape"], sharding.get("chunk_shape", [])
        encoding = meta.get("chunk_key_encoding", {})
        ok = (sharding.get("index_location", "end") == "end" and sharding.get("index_codecs") == INDEX_CODECS
              and len(inner) == len(shape) and outer[0] % inner[0] == 0
              and all(o == i == s for o, i, s in zip(outer[1:], inner[1:], shape[1:]))
              and encoding.get("name") in ("default", "v2")
              and encoding.get("configuration", {}).get("separator", "/") in ("/", ".")
              and ChunkCodec.handles(meta, sharding.get("codecs", [])))
        return cls(path, meta, sharding) if ok else None

    def _index_bytes(self) -> int:
        return 16 * self.per_shard + 4

    def _read_shard(self, s: int) -> list[np.ndarray | None]:
        """The inner chunks of shard ``s`` decoded (None: not stored); all None without a file."""
        try:
            with open(self._key(s), "rb") as f:
                data = f.read()
        except FileNotFoundError:
            return [None] * self.per_shard
        n = self._index_bytes()
        index, crc = data[-n:-4], data[-4:]
        if len(data) < n or _crc32c(index) != crc:
            raise ValueError(f"{self._key(s)}: the shard's index does not match its checksum")
        pairs = np.frombuffer(index, "<u8").reshape(self.per_shard, 2)
        return [None if off == _EMPTY else self.codec.decode(data[int(off):int(off) + int(size)])
                for off, size in pairs]

    def __getitem__(self, sel: slice) -> np.ndarray:
        lo, hi, step = sel.indices(self.shape[0])
        if step != 1:
            raise ValueError(f"{self.path}: only contiguous rows are read directly")
        parts = []
        for s in range(lo // self.shard, (hi - 1) // self.shard + 1 if hi > lo else 0):
            chunks = self._read_shard(s)
            first, last = s * self.per_shard, min((s + 1) * self.per_shard, -(-hi // self.block))
            for k in range(max(first, lo // self.block), last):
                chunk = chunks[k - first]
                parts.append(self.codec.empty() if chunk is None else chunk)
        return self.codec.rows(parts, lo, hi)

    def write_all(self, values) -> None:
        """Write the whole array (every shard file, one atomic write each; a shard of fill values only has no
        file), as Zarr's ``array[...] = values`` does."""
        n = self.shape[0]
        values = np.asarray(values, dtype=self.codec.dtype).reshape(self.shape)
        for s in range(-(-n // self.shard)):
            index = np.full((self.per_shard, 2), _EMPTY, dtype="<u8")
            buffers, offset = [], 0
            for j in range(self.per_shard):
                lo = (s * self.per_shard + j) * self.block
                if lo >= n:
                    break
                encoded = self.codec.encode(values[lo:lo + self.block])
                if encoded is None:  # fill values only: not stored, as Zarr does by default
                    continue
                buffers.append(encoded)
                index[j] = offset, len(encoded)
                offset += len(encoded)
            raw = index.tobytes()
            store_file(self._key(s), b"".join(buffers) + raw + _crc32c(raw) if buffers else None,
                       os.fspath(self.path))

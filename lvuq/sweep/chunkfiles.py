"""Direct reads and writes of the live chunk files that workers write (see :class:`ChunkFiles`).

Split from :mod:`lvuq.sweep.store`, which uses it for the live layout of
worker-written arrays and re-exports :class:`ChunkFiles`.
"""

from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path

import numpy as np

__all__ = ["ChunkCodec", "ChunkFiles", "TEMPORARY_FOLDER", "atomic_write", "store_file"]

#: the name of a folder written whole before it is renamed into place: a lease's next generation
#: (``tmp-<token>``, :mod:`lvuq.sweep.lease`); readers of the store pass over it
TEMPORARY_FOLDER = r"tmp-[0-9a-f]{32}"


class ChunkCodec:
    """The encoding of one chunk of a per-sample array: ``bytes`` (little endian) or ``vlen-utf8``, then
    optionally ``zstd`` - that of the live chunk files and of the inner chunks of lvuq's shards
    (:mod:`lvuq.sweep.shardfiles`). A chunk is stored whole: the last one of an array padded with the
    fill value."""

    def __init__(self, meta: dict, codecs: list, chunk_shape: tuple):
        import numcodecs

        self.chunk_shape = tuple(chunk_shape)
        self.string = meta["data_type"] == "string"
        self.dtype = np.dtype(object) if self.string else np.dtype(meta["data_type"]).newbyteorder("<")
        fill = meta["fill_value"]
        self.fill = fill if self.string else np.array(float("nan") if fill == "NaN" else fill, self.dtype)[()]
        zstd = codecs[1:]
        self.zstd = numcodecs.Zstd(**zstd[0].get("configuration", {})) if zstd else None
        self.vlen = numcodecs.VLenUTF8() if self.string else None

    @staticmethod
    def handles(meta: dict, codecs: list) -> bool:
        """Whether the data type and the codecs of a chunk are the kind described above."""
        dtype = meta.get("data_type")
        return bool(codecs and all(c.get("name") == "zstd" for c in codecs[1:]) and len(codecs) <= 2
                    and ((dtype == "string" and codecs[0].get("name") == "vlen-utf8")
                         or (dtype in _NUMERIC and codecs[0].get("name") == "bytes"
                             and codecs[0].get("configuration", {}).get("endian", "little") == "little")))

    def decode(self, data: bytes) -> np.ndarray:
        raw = self.zstd.decode(data) if self.zstd else data
        if self.string:
            return np.asarray(self.vlen.decode(raw), dtype=object).reshape(self.chunk_shape)
        return np.frombuffer(raw, dtype=self.dtype).reshape(self.chunk_shape)

    def empty(self) -> np.ndarray:
        return np.full(self.chunk_shape, self.fill, dtype=self.dtype)

    def rows(self, parts: list[np.ndarray], lo: int, hi: int) -> np.ndarray:
        """Rows ``lo:hi`` (native byte order) of consecutive decoded chunks ``parts``, the first of which holds
        row ``lo``; no rows for an empty range."""
        if hi <= lo:
            return np.empty((0,) + self.chunk_shape[1:], dtype=self.dtype.newbyteorder("="))
        first = (lo // self.chunk_shape[0]) * self.chunk_shape[0]
        out = np.concatenate(parts) if len(parts) > 1 else parts[0]
        return np.array(out[lo - first:hi - first], dtype=self.dtype.newbyteorder("="))

    def encode(self, rows: np.ndarray) -> bytes | None:
        """The stored bytes of a chunk's rows (fewer than a chunk: padded); None if all are the fill value
        (a chunk Zarr does not store by default)."""
        if rows.shape[0] < self.chunk_shape[0]:
            rows = np.concatenate([rows, self.empty()[rows.shape[0]:]])
        if _all_fill(rows, self.fill):
            return None
        raw = self.vlen.encode(rows.ravel()) if self.string else np.ascontiguousarray(rows).tobytes()
        return self.zstd.encode(raw) if self.zstd else raw


class ChunkFiles:
    """Direct reads and writes of the chunk files of one live worker-written array.

    The live layout (chunks of ``block`` samples, default chunk keys ``c/<k>``
    or ``c/<k>/0``, no sharding, codecs of :class:`ChunkCodec`) is simple enough to encode here, in the
    calling thread: one atomic file write (temporary file, ``os.replace``) per block,
    byte for byte what Zarr writes (tests/test_store.py checks it), without
    Zarr's event-loop round trips (~1 ms per array and task, most of a
    one-sample task's cost). As Zarr does by default, a block that is all
    fill value has no file. :meth:`of` returns None for any other layout;
    the caller then goes through Zarr.
    """

    def __init__(self, path: Path, meta: dict):
        self.path, self.shape = path, tuple(meta["shape"])
        self.block = int(meta["chunk_grid"]["configuration"]["chunk_shape"][0])
        self.codec = ChunkCodec(meta, meta["codecs"], (self.block,) + self.shape[1:])
        self.dtype = self.codec.dtype
        self.tail = f"{os.sep}0" if len(self.shape) == 2 else ""  # 2-D: one chunk across the columns
        self.root = f"{os.fspath(path)}{os.sep}c{os.sep}"  # str paths: pathlib costs ~20 us per chunk

    @classmethod
    def of(cls, path: Path, meta: dict | None = None) -> "ChunkFiles | None":
        """The direct I/O of the array at ``path`` (``meta``: its ``zarr.json``, read if not given) if its
        layout is the live one described above."""
        import json

        meta = json.loads((path / "zarr.json").read_text()) if meta is None else meta
        grid, codecs = meta.get("chunk_grid", {}), meta.get("codecs", [])
        ok = (grid.get("name") == "regular"
              and meta.get("chunk_key_encoding") == {"name": "default", "configuration": {"separator": "/"}}
              and len(meta["shape"]) in (1, 2) and not meta.get("storage_transformers")
              and (len(meta["shape"]) == 1 or grid["configuration"]["chunk_shape"][1] == meta["shape"][1])
              and ChunkCodec.handles(meta, codecs))
        return cls(path, meta) if ok else None

    def _file(self, k: int) -> str:
        return f"{self.root}{k}{self.tail}"

    def __getitem__(self, sel: slice) -> np.ndarray:
        lo, hi, _ = sel.indices(self.shape[0])
        parts = []
        for k in range(lo // self.block, (hi - 1) // self.block + 1 if hi > lo else 0):
            try:
                with open(self._file(k), "rb") as f:
                    parts.append(self.codec.decode(f.read()))
            except FileNotFoundError:
                parts.append(self.codec.empty())
        return self.codec.rows(parts, lo, hi)

    def write_all(self, values) -> None:
        """Write the whole array (one atomic write per block), as Zarr's ``array[...] = values`` does."""
        self[:] = values

    def __setitem__(self, sel: slice, values) -> None:
        """Write rows ``sel`` (whole blocks, or up to the end of the array), one atomic write per block."""
        lo, hi, _ = sel.indices(self.shape[0])
        if lo % self.block or (hi % self.block and hi != self.shape[0]):
            raise ValueError(f"{self.path}: rows {lo}:{hi} are not whole blocks of {self.block}")
        values = np.asarray(values, dtype=self.dtype).reshape((hi - lo,) + self.shape[1:])
        for k in range(lo // self.block, -(-hi // self.block)):
            data = self.codec.encode(values[k * self.block - lo:min((k + 1) * self.block, hi) - lo])
            store_file(self._file(k), data, os.fspath(self.path))


_NUMERIC = {"bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64", "float32", "float64"}


def _all_fill(values: np.ndarray, fill) -> bool:
    if values.dtype.kind == "f" and np.isnan(fill):
        return bool(np.isnan(values).all())
    return bool(np.all(values == fill))


def store_file(path: str, data: bytes | None, root: str) -> None:
    """Write a chunk's or a shard's file atomically (:func:`atomic_write`), or remove it where ``data`` is
    None (fill values only: no file, as Zarr does by default)."""
    if data is None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
    else:
        atomic_write(path, data, root)


def atomic_write(path: str, data: bytes, root: str) -> None:
    """Write a file whole or not at all (temporary file in the same folder, then ``os.replace``).

    Missing chunk folders below the array's folder ``root`` are created, never ``root`` itself:
    a store deleted under a running study is not recreated piecemeal by its workers (StoreError).
    """
    folder, name = os.path.split(path)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.{threading.get_ident()}.partial")
    try:
        f = open(tmp, "wb")
    except FileNotFoundError:
        parts = os.path.relpath(folder, root).split(os.sep)
        try:
            for k in range(1, len(parts) + 1):
                with contextlib.suppress(FileExistsError):
                    os.mkdir(os.path.join(root, *parts[:k]))
        except FileNotFoundError:
            from lvuq.errors import StoreError

            raise StoreError(f"{root}: the array's folder vanished (store deleted or moved?)") from None
        f = open(tmp, "wb")
    try:
        with f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:  # e.g. a full file system: no temporary file left behind
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise

"""lvuq's on-disk caches of per-machine, content-keyed results (PARDISO orderings, passed model checks,
nominal solutions, parsed meshes).

:func:`cache_dir` is ``$LVUQ_CACHE_DIR/<name>`` when that is set (``off``,
``0`` or ``none`` disable every cache), else ``$XDG_CACHE_HOME/lvuq/<name>``
(default ``~/.cache/lvuq/<name>``), else a folder in the temporary directory
- the first that can be created and written. Entries are keyed by content
(hashes), written atomically, and a damaged one is ignored and replaced, so
workers of one machine can share a cache and deleting it is always safe.
(The numba kernels keep their own cache, :mod:`lvuq.mechanics.kernels`.)
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

__all__ = ["cache_dir", "file_sha256", "has_entry", "load_array", "load_arrays", "save_array", "save_arrays",
           "save_text"]


def file_sha256(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes, read in 1 MiB blocks: the content key of a mesh (spec hash, cache keys)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def cache_dir(name: str) -> Path | None:
    """The writable folder of cache ``name`` (created), or None when caches are off or nothing is writable."""
    env = os.environ.get("LVUQ_CACHE_DIR", "")
    if env.lower() in ("off", "0", "none"):
        return None
    bases = [Path(env)] if env else []
    bases += [Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lvuq",
              Path(tempfile.gettempdir()) / f"lvuq-cache-{os.getuid() if hasattr(os, 'getuid') else 'user'}"]
    for base in bases:
        folder = base / name
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    return None


def load_array(name: str, key: str | None):
    """The numpy array kept under ``key`` in cache ``name``, or None (no key, caches off, no entry, or a
    damaged one, which the next :func:`save_array` replaces). The caller checks shape and dtype."""
    return _load(name, key, ".npy", lambda f: __import__("numpy").load(f, allow_pickle=False))


def load_arrays(name: str, key: str | None) -> dict | None:
    """The named arrays kept under ``key`` in cache ``name`` (:func:`save_arrays`), or None, as :func:`load_array`."""
    def read(f):
        import numpy as np

        with np.load(f, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    return _load(name, key, ".npz", read)


def save_array(name: str, key: str | None, array) -> None:
    """Keep ``array`` under ``key`` in cache ``name``: written to a temporary file and renamed (atomic, so
    workers writing the same entry at once are safe); a failure to write is ignored."""
    import numpy as np

    _save(name, key, ".npy", lambda f: np.save(f, np.asarray(array), allow_pickle=False))


def save_arrays(name: str, key: str | None, arrays: dict) -> None:
    """Keep the named ``arrays`` under ``key`` in cache ``name`` (one ``.npz``), as :func:`save_array`."""
    import numpy as np

    _save(name, key, ".npz", lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))


def has_entry(name: str, key: str | None) -> bool:
    """Whether cache ``name`` holds a marker ``key`` (:func:`save_text`); False with caches off."""
    folder = cache_dir(name) if key else None
    return folder is not None and (folder / key).is_file()


def save_text(name: str, key: str | None, text: str) -> None:
    """Keep a marker ``key`` with ``text`` in cache ``name`` (a passed check, say), as :func:`save_array`."""
    _save(name, key, "", lambda f: f.write(text.encode()))


def _load(name: str, key: str | None, suffix: str, read):
    folder = cache_dir(name) if key else None
    if folder is None or not (folder / f"{key}{suffix}").is_file():
        return None
    try:
        return read(folder / f"{key}{suffix}")
    except (OSError, ValueError, EOFError, KeyError):
        return None


def _save(name: str, key: str | None, suffix: str, write) -> None:
    folder = cache_dir(name) if key else None
    if folder is None:
        return
    tmp = folder / f".{key}.{os.getpid()}{suffix}"
    try:
        with open(tmp, "wb") as f:  # a file object: numpy adds no suffix of its own
            write(f)
        os.replace(tmp, folder / f"{key}{suffix}")
    except OSError:
        tmp.unlink(missing_ok=True)

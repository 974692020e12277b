"""Reading the shipped meshes: parsing the gmsh file against the on-disk cache of parsed meshes; prints JSON.

    python benchmarks/bench_mesh_read.py [--repeat 3]

``parse_s``: :func:`lvuq.fem.mesh._read_mesh` (meshio, the groups, the
checks); ``cached_s``: :func:`lvuq.fem.mesh.read_mesh` once the cache
``meshes`` holds the file; best of ``--repeat``, meshio imported first.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def main() -> None:
    import os

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    os.environ["LVUQ_CACHE_DIR"] = tempfile.mkdtemp(prefix="lvuq-bench-cache-")
    import meshio  # noqa: F401 - its import is not the reading

    from lvuq.fem.mesh import _read_mesh, read_mesh
    from machine import machine_info

    out = {"machine": machine_info(), "meshes": {}}
    for name in ("lv-coarse", "lv-medium", "lv-fine"):
        path = ROOT / "meshes" / f"{name}.msh"

        def best(f):
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                f()
                times.append(time.perf_counter() - t0)
            return round(min(times), 4)

        parse = best(lambda: _read_mesh(path, str(path)))
        read_mesh(path)  # fills the cache
        out["meshes"][name] = {"parse_s": parse, "cached_s": best(lambda: read_mesh(path))}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""A finished study's compaction and expansion, lvuq's own shard and chunk files against Zarr's; prints JSON.

    python benchmarks/bench_compact.py [--samples 20 1000 20000] [--repeats 5]

For each count N, an Ishigami study of N samples (``qmc = N``) is run by
``lvuq.workflow.run.run_study`` on a local cluster of 2 workers, without the
analysis, into a new store (the run compacts it). Then, ``--repeats`` times,
alternating:

- ``direct``: :func:`lvuq.sweep.compact.expand_study`, then
  :func:`~lvuq.sweep.compact.compact_study`, as ``lvuq`` does them (the data
  files and ``zarr.json`` written by lvuq: :mod:`lvuq.sweep.shardfiles`,
  :class:`lvuq.sweep.chunkfiles.ChunkFiles`);
- ``zarr``: the same with every read and write of the arrays' data through Zarr
  (``lvuq.sweep.store.direct_files`` returning None).

Medians in seconds; each rewrite's files are checked equal to the other's.
Also ``read_s``: :func:`lvuq.sweep.store.read_arrays` of the analysis' arrays
from the compacted study, both ways. Prints JSON with the machine
(:func:`machine.machine_info`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

STUDY = """[study]
name = "c{n}"
model = "ishigami"
[design]
orders = [1]
oversampling = [1]
validation = 0
qmc = {n}
"""


def _files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file() and "_lease" not in p.parts}


def one(folder: Path, n: int, repeats: int) -> dict:
    from lvuq.sweep import compact as cp
    from lvuq.sweep import store as st
    from lvuq.workflow.run import run_study

    path = folder / f"c{n}.toml"
    path.write_text(STUDY.format(n=n))
    store = folder / f"c{n}.zarr"
    summary = run_study(path, store=store, workers=2, analysis=False)
    study = f"c{n}"
    direct_files = st.direct_files
    times: dict[str, list] = {f"{w}_{k}": [] for w in ("direct", "zarr") for k in ("expand_s", "compact_s", "read_s")}
    layouts = {}
    for _ in range(repeats):
        for way in ("direct", "zarr"):
            st.direct_files = direct_files if way == "direct" else (lambda p: None)
            try:
                t = time.perf_counter()
                cp.expand_study(store, study)
                times[f"{way}_expand_s"].append(time.perf_counter() - t)
                live = _files(store / study)
                t = time.perf_counter()
                cp.compact_study(store, study)
                times[f"{way}_compact_s"].append(time.perf_counter() - t)
                t = time.perf_counter()
                st.read_arrays(store, study)
                times[f"{way}_read_s"].append(time.perf_counter() - t)
                layouts[way] = (live, _files(store / study))
            finally:
                st.direct_files = direct_files
    assert layouts["direct"] == layouts["zarr"], "lvuq's files differ from Zarr's"
    out = {"samples": n, "block": summary.get("block"), "files_live": len(layouts["direct"][0]),
           "files_compacted": len(layouts["direct"][1])}
    out.update({k: round(statistics.median(v), 4) for k, v in times.items()})
    out["compact_zarr_over_direct"] = round(out["zarr_compact_s"] / out["direct_compact_s"], 2)
    return out


def main() -> None:
    from machine import machine_info

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[20, 1000, 20000])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(Path(tmp), n, args.repeats) for n in args.samples]
    print(json.dumps({"machine": machine_info(), "runs": rows}, indent=2))


if __name__ == "__main__":
    main()

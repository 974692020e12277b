"""The cost of consolidating a store's metadata after a change of one study, against the studies in the store.

    python benchmarks/bench_consolidate.py [--studies 1 4 16 64] [--repeats 5]

For each count N, a store of N Ishigami studies is prepared as ``lvuq run``
prepares one (``lvuq.workflow.run.prepare``: the study group, its per-sample
arrays, provenance, lease), then the metadata of one study is changed and
consolidated, ``--repeats`` times each way:

- ``zarr_s``: Zarr's ``consolidate_metadata``, a walk of every node of the store;
- ``update_study_s``: :func:`lvuq.sweep.consolidation.update_study` with the
  root consolidated, as after every change but a compaction (the study's nodes
  read, the others' entries kept);
- ``all_nodes_s``: the same with the root's consolidated metadata removed first,
  as after a compaction (every node read by lvuq).

Medians in seconds, with the number of nodes; the results of the three are
checked equal. Prints JSON with the machine (:func:`machine.machine_info`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

STUDY = """[study]
name = "{name}"
model = "ishigami"
[design]
orders = [1, 2]
oversampling = [1, 2]
validation = 4
qmc = 6
"""


def _store(folder: Path, n: int) -> Path:
    from lvuq.workflow.run import prepare
    from lvuq.workflow.studyfile import load_study

    store = folder / f"s{n}.zarr"
    for k in range(n):
        path = folder / f"study{k}.toml"
        path.write_text(STUDY.format(name=f"study{k}"))
        prepare(store, load_study(path))
    return store


def _timed(f, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def one(folder: Path, n: int, repeats: int) -> dict:
    import zarr
    from zarr.storage import LocalStore

    from lvuq.sweep import store as st
    from lvuq.sweep.consolidation import update_study

    store = _store(folder, n)
    g = st.open_study(store, "study0", "r+")

    def change():
        g.attrs["changed"] = time.time_ns()

    def by_zarr():
        change()
        zarr.consolidate_metadata(LocalStore(store), zarr_format=3)

    def by_update():
        change()
        assert update_study(store, "study0")

    def by_all():
        change()
        st.drop_consolidated(store)
        assert update_study(store, "study0")

    def consolidated():
        return json.loads((store / "zarr.json").read_text())["consolidated_metadata"]

    out = {"studies": n}
    out["zarr_s"] = _timed(by_zarr, repeats)
    g.attrs["changed"] = 0
    zarr.consolidate_metadata(LocalStore(store), zarr_format=3)
    reference = consolidated()
    out["update_study_s"] = _timed(by_update, repeats)
    out["all_nodes_s"] = _timed(by_all, repeats)
    g.attrs["changed"] = 0
    assert update_study(store, "study0") and consolidated() == reference
    out["nodes"] = len(reference["metadata"])
    out["zarr_over_update_study"] = round(out["zarr_s"] / out["update_study_s"], 1)
    return out


def main() -> None:
    from machine import machine_info

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--studies", type=int, nargs="+", default=[1, 4, 16, 64])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # Zarr's note on consolidated metadata, at every call
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(Path(tmp), n, args.repeats) for n in args.studies]
    print(json.dumps({"machine": machine_info(), "runs": rows}, indent=2))


if __name__ == "__main__":
    main()

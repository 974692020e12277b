"""What the first touch of fresh memory costs on this machine, after an idle pause; prints JSON.

    python benchmarks/bench_first_touch.py [--mb 200] [--pause 5] [--rounds 2]

Each measurement is a new process that maps ``--mb`` MiB of anonymous memory
and writes one byte per 4 KiB page, once with transparent huge pages asked
for (``madvise(MADV_HUGEPAGE)``, what numpy does for arrays of 4 MiB and
more) and once without (``MADV_NOHUGEPAGE``), alternating, each after
``--pause`` seconds of sleep. A virtual machine whose guest reports free
memory to its host (Linux ``page_reporting``, listed under ``page_reporting``
below when the module is loaded) gets the memory that a process freed a few
seconds before back only through the host, page by page: on such a machine
every new process pays for the memory it touches first, and a cluster that
is kept running (``lvuq cluster start``) does not.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

CHILD = """
import mmap, sys, time
n, mode = int(sys.argv[1]) * 2**20, sys.argv[2]
m = mmap.mmap(-1, n, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
m.madvise(mmap.MADV_HUGEPAGE if mode == "huge" else mmap.MADV_NOHUGEPAGE)
view = memoryview(m)
t = time.perf_counter()
for i in range(0, n, 4096):
    view[i] = 1
print(time.perf_counter() - t)
"""


def _page_reporting() -> dict | None:
    folder = Path("/sys/module/page_reporting/parameters")
    if not folder.is_dir():
        return None
    return {p.name: p.read_text().strip() for p in sorted(folder.iterdir()) if p.is_file()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=int, default=200)
    ap.add_argument("--pause", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    from machine import machine_info

    runs = []
    for _ in range(args.rounds):
        for mode in ("huge", "4k"):
            time.sleep(args.pause)
            out = subprocess.run([sys.executable, "-c", CHILD, str(args.mb), mode], capture_output=True, text=True,
                                 check=True)
            seconds = float(out.stdout)
            runs.append({"pages": mode, "seconds": round(seconds, 4), "ms_per_mib": round(1e3 * seconds / args.mb, 3)})
    thp = Path("/sys/kernel/mm/transparent_hugepage/enabled")
    print(json.dumps({"machine": machine_info(), "mib": args.mb, "pause_s": args.pause,
                      "transparent_hugepage": thp.read_text().strip() if thp.exists() else None,
                      "page_reporting": _page_reporting(), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()

"""Small LV studies end to end, as a user runs them, against their ideal; prints JSON.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_latency.py [--mesh meshes/lv-medium.msh]
        [--samples 20] [--scaling-samples 60] [--scaling-rounds N] [--no-scaling] [--rounds N] [--kept] [--spawned]
        [--against OLD_SRC] [--processes]

1. ``latency``: a Model A study (9 inputs, PCE order 1, ``--samples`` collocation
   samples, lv-medium P1) run by ``python -m lvuq.cli -v run --workers 2`` in a
   subprocess into a new store, report included. Its stderr lines are stamped
   on arrival; the phases (start-up, checks, cluster, prepare, sampling,
   analysis, report, shutdown) come from the run record of the store
   (:mod:`lvuq.workflow.phases`; for an older lvuq without them, from its log
   lines: first result, last result, report written). ``ideal`` = the sum of
   the samples' in-worker solve times (store column ``wall_time``) / workers;
   ``ratio_to_ideal`` = end to end (process start to exit) / ideal. ``cpu_s``:
   CPU seconds of the command and its worker processes (``getrusage`` of
   children: the command waits for its workers' fork server, which has
   waited for them); ``machine_cpu_s``: CPU seconds of the whole machine
   during the run (``/proc/stat``; includes anything else running). CPU
   seconds are inflated less than wall times by a loaded machine.
   ``cpu_floor_s`` = ``cpu_s`` (on a kept cluster, whose workers are not the
   command's children: ``machine_cpu_s``) / the machine's cores: the soonest any order of
   the command's work could end; ``cpu_floor_ratio`` = that / ideal, the
   lowest ``ratio_to_ideal`` reachable without removing work (imports,
   warm-up, analysis) rather than overlapping it.
2. ``scaling``: the ``--scaling-samples`` study end to end on 1 and on 2
   workers (``speedup``; with ``--scaling-rounds N``, N pairs one after the
   other, ``speedups`` and their median, since the host's speed drifts
   between runs), and the cost of a sweep sample: the median in-worker
   time of the 2-worker run's samples against a warm-neighbour solve of
   ``bench_solve.py`` (``--case medium P1``, best of 3, same machine, just
   before).
3. ``--kept``: the 20-sample study on a kept local cluster (``lvuq cluster start``;
   ``lvuq run`` with no cluster option uses it), as many small studies run:
   one run fills the workers, then ``--rounds`` runs of neighbouring studies
   (every input mean moved by 0.25, 0.5, ... of its std, so no point repeats
   an earlier one). ``kept.start_s``: the ``lvuq cluster start`` command. With
   the scaling runs, ``kept_scaling`` too: the ``--scaling-samples`` study on a
   kept cluster of 1 and of 2 workers (each after a first study there).
4. ``--spawned``: the 20-sample study with spawned workers too
   (``LVUQ_WORKER_FORK=0``: each imports anew, Dask's default), alternating
   with the forked ones.
5. ``--against OLD_SRC``: the 20-sample study with an older lvuq too
   (``git archive main lvuq | tar -x -C OLD_SRC``), the two alternating, so both
   see the same machine load.
6. ``--processes``: ``peak_pss_mb`` of every run, the largest sum of the
   proportional set sizes of the command and its descendants (psutil, every
   0.2 s; pages shared copy-on-write counted once), besides ``peak_rss_mb``
   (their resident sets summed, shared pages counted in each), and
   ``driver_cpu_s``: the CPU seconds of the command's own process (the
   driver: scheduler, nannies, store) in each phase of the run, to 0.2 s
   (on a kept cluster the command only hands the run to a driver that the
   kept cluster forks: nearly nothing).
   Off by default: reading the processes' memory maps costs CPU beside the run.

On-disk caches (numba kernels, PARDISO orderings, model checks) are warm:
each measured run follows one that filled them. The measured trees' modules
are byte-compiled first (``compileall``, as ``pip install`` does), so that
``PYTHONDONTWRITEBYTECODE`` in the environment does not add their compilation
to every start. The machine
(:func:`machine.machine_info`) and the load average are in the output.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from machine import machine_info  # noqa: E402

#: log lines of an lvuq without phases -> the event they mark
_MARKERS = {"samples to run": "submitted", "measured": "first_result", "report written": "report_written"}


def study_file(folder: Path, mesh: Path, n: int, name: str, shift: float = 0.0) -> Path:
    """Model A (its 9 inputs) with ``n`` collocation samples of a PCE of order 1, no validation or QMC;
    ``shift``: every mean moved by that many stds."""
    from bench_scaling import study_file as model_a

    return model_a(folder, mesh, n, name=name, shift=shift)


def _cpu_machine() -> float:
    """CPU seconds the whole machine has spent (user, nice, system, irq, softirq; ``/proc/stat``), 0 elsewhere."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return sum(int(fields[i]) for i in (1, 2, 3, 6, 7)) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _env(src: Path = ROOT) -> dict:
    return dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")


#: whether every run also samples its processes (``--processes``)
PROCESSES = {"sample": False}


def _process_sampler(pid: int, interval: float = 0.2):
    """A thread that records the peak PSS and RSS sums (bytes) of process ``pid`` and its descendants, and the
    CPU seconds of ``pid`` itself over time (``cpu``: (unix time, seconds) pairs); its ``result`` dict is
    filled until the process ends."""
    import threading

    import psutil

    result = {"pss": 0, "rss": 0, "cpu": []}

    def sample():
        try:
            root = psutil.Process(pid)
        except psutil.Error:
            return
        while True:
            try:
                procs = [root, *root.children(recursive=True)]
            except psutil.Error:
                return
            pss = rss = 0
            for q in procs:
                try:
                    m = q.memory_full_info()
                except psutil.Error:
                    continue
                pss, rss = pss + getattr(m, "pss", m.rss), rss + m.rss
            result["pss"], result["rss"] = max(result["pss"], pss), max(result["rss"], rss)
            try:
                times = root.cpu_times()
                result["cpu"].append((time.time(), times.user + times.system))
            except psutil.Error:
                pass
            try:
                if not root.is_running() or root.status() == psutil.STATUS_ZOMBIE:
                    return
            except psutil.Error:
                return
            time.sleep(interval)

    thread = threading.Thread(target=sample, daemon=True)
    thread.result = result
    thread.start()
    return thread


def run_cli(study: Path, store: Path, workers: int, src: Path = ROOT, kept: bool = False,
            extra_env: dict | None = None) -> dict:
    """``lvuq -v run`` in a subprocess: end to end wall and CPU time, stamped stderr lines, exit code.
    ``kept``: no cluster option, so that the kept cluster runs it; ``extra_env``: added to its environment;
    with ``--processes`` (:data:`PROCESSES`) the peak memory of its processes and the command's CPU over time."""
    env = dict(_env(src), **(extra_env or {}))
    cmd = [sys.executable, "-m", "lvuq.cli", "-v", "run", str(study), "--store", str(store),
           "--report-dir", str(store.parent / f"report-{store.stem}")] + ([] if kept else ["--workers", str(workers)])
    cpu0, mcpu0 = _cpu_children(), _cpu_machine()
    t0 = time.time()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=store.parent)
    sampler = _process_sampler(p.pid) if PROCESSES["sample"] else None
    lines = [(round(time.time() - t0, 3), line.rstrip()) for line in p.stderr]
    stdout = p.stdout.read()
    rc = p.wait()
    wall = time.time() - t0
    memory = {}
    if sampler is not None:
        sampler.join(timeout=5)
        memory = {"peak_pss_mb": round(sampler.result["pss"] / 2**20, 1),
                  "peak_rss_mb": round(sampler.result["rss"] / 2**20, 1), "cpu_trace": sampler.result["cpu"]}
    events = {}
    for t, line in lines:
        for pattern, event in _MARKERS.items():
            if pattern in line and event not in events:
                events[event] = t
        if " done (" in line:
            events["last_progress"] = t
    return {"workers": workers, "exit": rc, "wall_s": round(wall, 3), "cpu_s": round(_cpu_children() - cpu0, 3),
            "machine_cpu_s": round(_cpu_machine() - mcpu0, 2),
            "log_events": events, "stderr_tail": [ln for _, ln in lines[-3:]] if rc else [],
            "report": next((ln.split("report: ", 1)[1] for ln in stdout.splitlines() if ln.startswith("report: ")), None),
            "t0": t0, "lines": [ln for _, ln in lines], **memory}


def store_facts(store: Path, study: str, workers: int) -> dict:
    """In-worker sample times, the ideal, the phases of the run record."""
    import numpy as np

    from lvuq.sweep import store as st
    from lvuq.sweep.provenance import run_records

    a = st.read_arrays(store, study, ["wall_time", "newton_iterations", "status", "finished_at"])
    ok = a["status"] == st.OK
    wall = np.asarray(a["wall_time"], dtype=float)[ok]
    runs = run_records(st.read_attrs(store, study))
    rec = runs[-1] if runs else {}
    return {"n_ok": int(ok.sum()), "solve_sum_s": round(float(wall.sum()), 3),
            "ideal_s": round(float(wall.sum()) / workers, 3),
            "sample_median_s": round(float(np.median(wall)), 4), "sample_mean_s": round(float(wall.mean()), 4),
            "newton_median": float(np.median(np.asarray(a["newton_iterations"])[ok])),
            "newton_mean": round(float(np.mean(np.asarray(a["newton_iterations"])[ok])), 2),
            "phases": rec.get("phases"), "process_start": rec.get("process_start"),
            "finished_at": np.asarray(a["finished_at"], dtype=float)[ok]}


def one(folder: Path, mesh: Path, n: int, workers: int, tag: str, src: Path = ROOT, kept: bool = False,
        shift: float = 0.0, extra_env: dict | None = None) -> dict:
    """One measured run of the n-sample study (into a new store) and what its store says."""
    study = study_file(folder, mesh, n, name=f"lat{n}", shift=shift)
    store = folder / f"{tag}.zarr"
    out = run_cli(study, store, workers, src, kept=kept, extra_env=extra_env)
    lines = out.pop("lines", [])
    trace = out.pop("cpu_trace", None)
    if kept and not any("on the kept local cluster" in line for line in lines):
        out["exit"] = out["exit"] or -1
        out["error"] = "the run did not use the kept cluster"
    if out["exit"] != 0:
        return out
    facts = store_facts(store, f"lat{n}", workers)
    fin = facts.pop("finished_at")
    out.update(facts)
    out["first_sample_done_s"] = round(float(fin.min() - out["t0"]), 3)
    out["last_sample_done_s"] = round(float(fin.max() - out["t0"]), 3)
    out["ratio_to_ideal"] = round(out["wall_s"] / facts["ideal_s"], 2) if facts["ideal_s"] else None
    # no order of the work can end sooner than the command's CPU seconds spread over the machine's cores
    cores = os.cpu_count() or 1
    out["cpu_floor_s"] = round((out["machine_cpu_s"] if kept else out["cpu_s"]) / cores, 3)
    out["cpu_floor_ratio"] = round(out["cpu_floor_s"] / facts["ideal_s"], 2) if facts["ideal_s"] else None
    ph = facts.get("phases") or {}
    if trace and ph and facts.get("process_start"):
        out["driver_cpu_s"] = _cpu_by_phase(trace, ph, float(facts["process_start"]))
    if ph:
        start = ph.get("start-up", {}).get("seconds", 0.0)
        ready = max(ph.get("checks", {}).get("end", 0.0), ph.get("cluster", {}).get("end", 0.0))
        out["startup_to_running_cluster_s"] = round(max(start, ready), 3)
        ar = [ph[k]["seconds"] for k in ("analysis", "report") if k in ph]
        out["analysis_and_report_s"] = round(sum(ar), 3) if ar else None
    out.pop("t0")
    return out


def _cpu_by_phase(trace: list, phases: dict, origin: float) -> dict:
    """The CPU seconds a process spent in each phase (seconds since ``origin``) from its sampled (unix time,
    CPU seconds) trace: the last sample at or before the phase's end minus the last at or before its start."""
    import bisect

    times = [t for t, _ in trace]

    def at(t: float) -> float:
        k = bisect.bisect_right(times, t) - 1
        return trace[k][1] if k >= 0 else 0.0

    return {name: round(at(origin + p["end"]) - at(origin + p["start"]), 2) for name, p in phases.items()}


def warm_neighbour(mesh: str = "medium") -> dict:
    """bench_solve.py's warm-neighbour solve on the same mesh (P1), in its own process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_solve.py"), "--case", mesh, "P1", "--repeat",
                        "3"], capture_output=True, text=True, env=env, check=True)
    case = json.loads(p.stdout)
    return {"warm_wall_s": case["warm"]["wall_time"], "warm_cpu_s": case["warm"]["cpu_time"],
            "warm_newton": case["warm"]["total_newton_iterations"], "cold_wall_s": case["cold"]["wall_time"]}


def _kept(folder: Path, workers: int = 2):
    """``lvuq cluster start --workers N`` in a folder of the benchmark's (a context: stopped at the end);
    yields the seconds the command took."""
    import contextlib

    @contextlib.contextmanager
    def kept():
        env = dict(_env(), LVUQ_CLUSTER_DIR=str(folder / f"kept-cluster-{workers}"))
        os.environ["LVUQ_CLUSTER_DIR"] = env["LVUQ_CLUSTER_DIR"]  # run_cli's subprocesses inherit it
        t0 = time.time()
        subprocess.run([sys.executable, "-m", "lvuq.cli", "-q", "cluster", "start", "--workers", str(workers)],
                       env=env, check=True, capture_output=True)
        try:
            yield time.time() - t0
        finally:
            subprocess.run([sys.executable, "-m", "lvuq.cli", "-q", "cluster", "stop"], env=env, check=False)
            os.environ.pop("LVUQ_CLUSTER_DIR")

    return kept()


def kept_runs(folder: Path, mesh: Path, n: int, rounds: int) -> dict:
    """The n-sample study on a kept cluster: its start, a first run, then ``rounds`` neighbouring studies."""
    with _kept(folder) as start_s:
        first = one(folder, mesh, n, 2, "kept-first", kept=True)
        runs = [one(folder, mesh, n, 2, f"kept{k}", kept=True, shift=0.25 * (k + 1)) for k in range(rounds)]
    ok = [r for r in runs if r["exit"] == 0]
    best = min(ok, key=lambda r: r["ratio_to_ideal"], default=runs[0])
    return {"start_s": round(start_s, 3), "first": first, "runs": runs, "best": best,
            "median_ratio_to_ideal": statistics.median(r["ratio_to_ideal"] for r in ok) if ok else None,
            "targets": {"ratio_to_ideal": 2.0, "startup_to_running_cluster_s": 1.5, "analysis_and_report_s": 1.0}}


def kept_scaling(folder: Path, mesh: Path, n: int) -> dict:
    """The n-sample study on a kept cluster of 1 and of 2 workers, each after a first study there that built
    the workers' forward maps (means moved by 0.5 std, so that no point repeats)."""
    by = {}
    for w in (1, 2):
        with _kept(folder, w):
            one(folder, mesh, n, w, f"kept-scale-first{w}", kept=True, shift=-0.5)
            by[w] = one(folder, mesh, n, w, f"kept-scale{w}", kept=True)
    ok = all(r["exit"] == 0 for r in by.values())
    return {"samples": n, "runs": by, "speedup": round(by[1]["wall_s"] / by[2]["wall_s"], 3) if ok else None,
            "targets": {"speedup": 1.7}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "lv-medium.msh"))
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--scaling-samples", type=int, default=60)
    ap.add_argument("--no-scaling", action="store_true", help="only the small study")
    ap.add_argument("--scaling-rounds", type=int, default=1,
                    help="pairs of scaling runs (1 then 2 workers), for the spread of the speedup")
    ap.add_argument("--against", type=Path, default=None, help="source tree of an older lvuq (its lvuq/ inside)")
    ap.add_argument("--rounds", type=int, default=1, help="measured runs of the small study (the best is summarised)")
    ap.add_argument("--kept", action="store_true", help="also the small study on a kept cluster (lvuq cluster start)")
    ap.add_argument("--spawned", action="store_true",
                    help="also the small study with spawned workers (LVUQ_WORKER_FORK=0), alternating with forked ones")
    ap.add_argument("--processes", action="store_true",
                    help="also the peak memory of every run (PSS and RSS of the command and its descendants) and "
                         "the command's own CPU seconds per phase")
    args = ap.parse_args()
    PROCESSES["sample"] = args.processes
    mesh = Path(args.mesh).resolve()
    import compileall

    for src in [ROOT] + ([args.against.resolve()] if args.against else []):
        compileall.compile_dir(str(src / "lvuq"), quiet=1)
    out = {"machine": machine_info(), "load_average_before": os.getloadavg(), "mesh": str(mesh)}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        one(folder, mesh, args.samples, 2, "fill")  # fills the on-disk caches (kernels, orderings, checks)
        if args.against:
            one(folder, mesh, args.samples, 2, "fill-old", src=args.against.resolve())
        runs, old, spawned = [], [], []
        for k in range(args.rounds):
            runs.append(one(folder, mesh, args.samples, 2, f"new{k}"))
            if args.spawned:
                spawned.append(one(folder, mesh, args.samples, 2, f"spawned{k}", extra_env={"LVUQ_WORKER_FORK": "0"}))
            if args.against:
                old.append(one(folder, mesh, args.samples, 2, f"old{k}", src=args.against.resolve()))
        best = min((r for r in runs if r["exit"] == 0), key=lambda r: r["wall_s"], default=runs[0])
        out["latency"] = {"samples": args.samples, "workers": 2, "best": best, "runs": runs,
                          "targets": {"ratio_to_ideal": 2.0, "startup_to_running_cluster_s": 1.5,
                                      "analysis_and_report_s": 1.0}}
        if spawned:
            out["spawned"] = {"runs": spawned, "ratio_to_ideal": sorted(r.get("ratio_to_ideal") for r in spawned),
                              "forked_ratio_to_ideal": sorted(r.get("ratio_to_ideal") for r in runs)}
        if old:
            out["against"] = {"src": str(args.against), "runs": old,
                              "best_wall_s": min(r["wall_s"] for r in old if r["exit"] == 0)}
        if args.kept:
            out["kept"] = kept_runs(folder, mesh, args.samples, max(args.rounds, 2))
        if not args.no_scaling:
            ref = warm_neighbour()
            pairs = [{w: one(folder, mesh, args.scaling_samples, w, f"scale{w}-{k}") for w in (1, 2)}
                     for k in range(args.scaling_rounds)]  # 1 then 2 workers, round after round
            by = pairs[0]
            ok = all(r["exit"] == 0 for pair in pairs for r in pair.values())
            speedups = [round(pair[1]["wall_s"] / pair[2]["wall_s"], 3) for pair in pairs] if ok else []
            out["scaling"] = {"samples": args.scaling_samples, "runs": by, "warm_neighbour": ref,
                              "speedup": speedups[0] if ok else None,
                              "sample_median_vs_warm_neighbour": (round(by[2]["sample_median_s"] / ref["warm_wall_s"], 3)
                                                                  if ok else None),
                              "targets": {"speedup": 1.7, "sample_median_vs_warm_neighbour": 1.3}}
            if args.scaling_rounds > 1:
                out["scaling"].update(rounds=pairs[1:], speedups=speedups,
                                      speedup_median=statistics.median(speedups) if ok else None)
            if args.kept:
                out["kept_scaling"] = kept_scaling(folder, mesh, args.scaling_samples)
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""Worker processes of lvuq's local clusters, forked from a fork server that has imported what they need."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from helpers import cli_env


#: a new process that starts a local cluster (as lvuq run does) and prints what its workers hold
SCRIPT = textwrap.dedent("""
    import json, os, sys
    from distributed import Client
    from lvuq.sweep import workerfork
    from lvuq.sweep.clusters import close_cluster, local_cluster
    from lvuq.workflow.run import preload_report_on_workers

    def facts():
        import dask

        return {"solver": "lvuq.mechanics.solution" in sys.modules, "figures": "matplotlib.figure" in sys.modules,
                "blas": os.environ.get("OMP_NUM_THREADS"), "mark": os.environ.get("LVUQ_TEST_FORK_MARK"),
                "cwd": os.getcwd(), "profile": dask.config.get("distributed.worker.profile.enabled"),
                "ppid": os.getppid(), "pid": os.getpid(), "numba": "numba" in sys.modules,
                "shadowed": getattr(sys.modules.get("numba"), "SHADOW", False),
                "safe_path": os.environ.get("PYTHONSAFEPATH"), "png": png(),
                "set_doc": "Properties:" in (sys.modules["matplotlib.lines"].Line2D.set.__doc__ or "")}  # png() imported it

    def png():  # a figure drawn in the worker: what the report's tasks do
        import io
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(2, 2))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.plot([0, 1], [1, 0], label="$S_i$")
        ax.legend()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()[:4] == b"\\x89PNG"

    preload_report_on_workers()
    os.chdir(sys.argv[2])  # a folder with a numba.py: the fork server starts here
    if workerfork.enabled():
        workerfork.start()
    os.environ["LVUQ_TEST_FORK_MARK"] = "set-after-the-fork-server-started"
    os.chdir(sys.argv[1])
    lc = local_cluster(2, 1)
    with Client(lc) as client:
        first = list(client.run(facts).values())
        restarted = []
        if "--kill" in sys.argv:  # one worker killed: its nanny starts it again
            import signal, time

            killed = next(iter(client.run(os.getpid).values()))
            os.kill(killed, signal.SIGKILL)
            deadline = time.monotonic() + 120
            while not restarted and time.monotonic() < deadline:
                time.sleep(0.2)
                try:
                    now = client.run(facts, wait=True)
                except Exception:  # the killed worker is still listed
                    continue
                restarted = [f for f in now.values() if f["pid"] != killed and f["pid"] not in
                             [g["pid"] for g in first]]
    close_cluster(lc)
    facts = first
    import resource

    stopped = workerfork.stop()  # the fork server waited for: its workers' CPU and memory are our children's
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    import matplotlib.lines

    print(json.dumps({"facts": facts, "restarted": restarted, "pid": os.getpid(), "preloads": workerfork.preloads(), "stopped": stopped,
                      "children_maxrss_kb": rss, "set_doc": "Properties:" in matplotlib.lines.Line2D.set.__doc__}))
""")


def _run(tmp_path, *args, **env) -> dict:
    shadow = tmp_path / "shadow"
    shadow.mkdir(exist_ok=True)
    (shadow / "numba.py").write_text("SHADOW = True\n")
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path), str(shadow), *args], capture_output=True,
                       text=True, timeout=300, env=dict(cli_env(), **env))
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_forked_workers_start_with_the_solver_and_figures_imported_in_this_process_s_environment(tmp_path):
    out = _run(tmp_path)
    assert out["preloads"] == ["lvuq.sweep.workerimports", "lvuq.workflow.workerimports"]
    assert out["stopped"] and out["children_maxrss_kb"] > 100_000, out  # a worker with the solver imported
    assert len(out["facts"]) == 2
    for f in out["facts"]:
        assert f["solver"] and f["figures"], f  # imported by the fork server, not by a task
        assert f["mark"] == "set-after-the-fork-server-started" and f["cwd"] == str(tmp_path), f
        assert f["blas"] == "1" and f["profile"] is False, f
        assert f["ppid"] != out["pid"], f  # a child of the fork server
        # the fork server started in a folder with a numba.py preloaded the real numba, and left no
        # PYTHONSAFEPATH to the workers (their commands run as the user's would)
        assert f["numba"] and not f["shadowed"] and f["safe_path"] is None, f
        # figures draw; the fork server left out matplotlib's property tables in docstrings, nothing else
        assert f["png"] and not f["set_doc"], f
    assert out["set_doc"]  # this process's matplotlib is as it comes


def test_a_worker_its_nanny_starts_again_is_forked_too(tmp_path):
    out = _run(tmp_path, "--kill")
    assert len(out["restarted"]) == 1, out
    f = out["restarted"][0]
    assert f["solver"] and f["figures"] and f["ppid"] != out["pid"], f  # from the fork server, not spawned
    assert f["mark"] == "set-after-the-fork-server-started" and f["cwd"] == str(tmp_path), f
    assert f["blas"] == "1" and f["profile"] is False and f["safe_path"] is None, f


def test_lvuq_worker_fork_0_spawns_workers_that_import_anew(tmp_path):
    out = _run(tmp_path, LVUQ_WORKER_FORK="0")
    assert not out["stopped"]  # no fork server
    for f in out["facts"]:
        assert not f["solver"] and not f["figures"], f
        assert f["blas"] == "1" and f["profile"] is False and f["cwd"] == str(tmp_path), f
        assert f["mark"] == "set-after-the-fork-server-started" and f["ppid"] == out["pid"], f


def test_lvuq_worker_profile_1_keeps_dask_s_profiler(tmp_path):
    assert all(f["profile"] is True for f in _run(tmp_path, LVUQ_WORKER_PROFILE="1")["facts"])


def test_a_module_that_does_not_import_leaves_the_fork_server_running():
    script = ("import json, os, sys; from lvuq.sweep import workerimports as w; "
              "print(json.dumps([w.preload(('lvuq_no_such_module_for_test', 'lvuq.no_such_module', 'json')), "
              "w.IN_FORK_SERVER, os.environ.get('OMP_NUM_THREADS')])); sys.exit(3)")
    env = {k: v for k, v in cli_env().items() if k != "OMP_NUM_THREADS"}
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env)
    # imported outside a fork server it only imports: the process keeps its environment and its exit status
    # (a test run that imports it must still fail when a test fails)
    assert p.returncode == 3, p.stderr[-3000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == [["json"], False, None]


def test_a_fork_server_that_forked_no_worker_is_killed_at_the_end_not_waited_for():
    """A command that stops before its cluster (a bad study file) does not wait for the server's imports."""
    script = textwrap.dedent("""
        import json, resource
        from lvuq.sweep import workerfork

        started = workerfork.start()
        stopped = workerfork.stop()
        cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
        print(json.dumps({"started": started, "stopped": stopped, "cpu_s": cpu.ru_utime + cpu.ru_stime}))
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=cli_env())
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    # ended and reaped; its preload (Dask, numpy, numba, the solver: well over 1 s of CPU) was cut short
    assert out["started"] and out["stopped"] and out["cpu_s"] < 0.6, out

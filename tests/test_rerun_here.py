"""`lvuq run` of a study whose samples are all recorded: analysis and report in the command's own process."""

from __future__ import annotations

import re

from helpers import leftovers, run_cli, write_study

DESIGN = "orders = [1, 2]\noversampling = [2]\nvalidation = 5\nqmc = 20"


def _tables(stdout: str) -> str:
    return "\n".join(line for line in stdout.splitlines() if line.startswith("|"))


def test_a_recorded_study_is_analysed_without_a_cluster(tmp_path):
    p = write_study(tmp_path, name="done", design=DESIGN)
    store = tmp_path / "st.zarr"
    first = run_cli("-v", "run", str(p), "--store", str(store), "--out", str(tmp_path / "r1"), timeout=300)
    assert first.returncode == 0, first.stderr
    assert "phase cluster" in first.stderr and "samples to run" in first.stderr
    again = run_cli("-v", "run", str(p), "--store", str(store), "--out", str(tmp_path / "r2"), timeout=300)
    assert again.returncode == 0, again.stderr
    assert "nothing to run" in again.stderr and "phase analysis" in again.stderr
    assert "phase cluster" not in again.stderr and "dashboard" not in again.stderr, again.stderr
    assert _tables(again.stdout) == _tables(first.stdout) and "x2" in _tables(again.stdout)
    assert f"report: {tmp_path / 'r2' / 'report.md'}" in again.stdout
    figures = sorted(f.name for f in (tmp_path / "r1").glob("*.png"))
    assert figures and sorted(f.name for f in (tmp_path / "r2").glob("*.png")) == figures
    assert leftovers(store) == []
    # more samples asked for: the study is not recorded whole any more, and a cluster runs them
    more = write_study(tmp_path / "more", name="done", design=DESIGN.replace("qmc = 20", "qmc = 24"))
    ext = run_cli("-v", "run", str(more), "--store", str(store), "--out", str(tmp_path / "r3"), timeout=300)
    assert ext.returncode == 0, ext.stderr
    assert re.search(r"\b4 of \d+ samples to run", ext.stderr) and "phase cluster" in ext.stderr, ext.stderr

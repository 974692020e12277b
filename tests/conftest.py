"""Fixtures shared by the whole test suite.

``cluster_address``: one real LocalCluster of 2 worker processes (1 thread
each, BLAS threads pinned to one) for the whole session; tests that must
break a cluster (kill workers) start their own.

``slurm``: a real SLURM cluster on this machine (munged, slurmctld, slurmd;
:mod:`slurmcluster`), started once per session, skipped where it cannot start.
"""

from __future__ import annotations

import os
import tempfile

import pytest

from helpers import ENV1
from slurmcluster import slurm, slurm_ishigami, slurm_session  # noqa: F401 - a real SLURM cluster (tests/slurmcluster.py)

# A kept local cluster (lvuq cluster start) of whoever runs the suite is never used by its commands: the
# suite looks for one in a folder of its own (tests/test_kept_cluster.py starts its own there).
os.environ["LVUQ_CLUSTER_DIR"] = tempfile.mkdtemp(prefix="lvuq-test-cluster-")


@pytest.fixture(scope="session")
def cluster_address():
    """A LocalCluster of 2 worker processes, 1 thread each, for the whole session."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      env=dict(ENV1)) as lc:
        yield lc.scheduler_address


@pytest.fixture(autouse=True)
def _sigpipe_ignored():
    """Keep SIGPIPE ignored, as Python sets it: ``gmsh.initialize()`` (gmsh test meshes,
    cardiac-geometries) resets it to the default action, and the next write of the
    in-process scheduler to a closed socket would then kill the whole test run (exit 141)."""
    import signal

    yield
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)

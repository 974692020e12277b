"""What the workers of lvuq's local clusters import for the analysis and the report, before they are forked.

A second preload of the fork server (:mod:`lvuq.sweep.workerfork`), named by
the workflows that start local clusters
(:func:`lvuq.workflow.run.preload_report_on_workers`): the analysis, the
report's figures and matplotlib with a first figure drawn (fonts, legend,
mathtext loaded; :func:`lvuq.workflow.run.prefetch_analysis`, what idle
workers otherwise do at the end of a study). Nothing here may fail the fork
server: what does not import or draw is skipped, and the workers import it
when a task needs it (without matplotlib the driver draws the figures).

In the fork server, matplotlib's table of settable properties in the
docstring of every Artist class's ``set`` (``matplotlib.artist.kwdoc``,
built when each class is defined) is left empty: 0.1 s of the 0.6 s this
preload takes, on the path to the workers' start, for docstrings that no
worker shows. Only there, and only where matplotlib was not imported before.
"""

from __future__ import annotations

import sys


def _no_property_tables() -> None:
    from lvuq.sweep.workerimports import IN_FORK_SERVER

    if not IN_FORK_SERVER or "matplotlib.artist" in sys.modules:
        return
    import matplotlib.artist

    if callable(getattr(matplotlib.artist, "kwdoc", None)):
        matplotlib.artist.kwdoc = lambda artist: ""


try:
    _no_property_tables()
except Exception:  # noqa: BLE001 - no matplotlib: nothing to leave out
    pass
try:
    from lvuq.workflow.run import prefetch_analysis

    prefetch_analysis()
except Exception:  # noqa: BLE001 - no matplotlib: the figures are drawn by the driver
    pass

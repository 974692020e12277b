"""What the workers of lvuq's local clusters import for the analysis and the report, before they are forked.

A second preload of the fork server (:mod:`lvuq.sweep.workerfork`), named by
the workflows that start local clusters (:data:`NAME`, passed to
:func:`lvuq.sweep.workerfork.also_preload`): the analysis, the report's
figures and matplotlib with a first figure drawn (fonts, legend, mathtext
loaded), so that no worker imports them at the end of a study. Nothing here
may fail the fork server: what does not import or draw is skipped, and the
workers import it when a task needs it (without matplotlib the driver draws
the figures).
"""

from __future__ import annotations

from lvuq.sweep.workerimports import preload

#: this module, as the fork server imports it
NAME = __name__
MODULES = ("lvuq.workflow.run", "lvuq.workflow.analysis", "lvuq.workflow.plots")

loaded = preload(MODULES)
try:
    from lvuq.workflow.plots import prefetch

    prefetch()
except Exception:  # noqa: BLE001 - no matplotlib: the figures are drawn by the driver
    pass

"""What the workers of lvuq's local clusters import for the analysis and the report, before they are forked.

A second preload of the fork server (:mod:`lvuq.sweep.workerfork`), named by
the workflows that start local clusters
(:func:`lvuq.workflow.run.preload_report_on_workers`): the analysis, the
report's figures and matplotlib with a first figure drawn (fonts, legend,
mathtext loaded; :func:`lvuq.workflow.run.prefetch_analysis`, what idle
workers otherwise do at the end of a study). Nothing here may fail the fork
server: what does not import or draw is skipped, and the workers import it
when a task needs it (without matplotlib the driver draws the figures).
"""

from __future__ import annotations

try:
    from lvuq.workflow.run import prefetch_analysis

    prefetch_analysis()
except Exception:  # noqa: BLE001 - no matplotlib: the figures are drawn by the driver
    pass

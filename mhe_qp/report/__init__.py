"""``mhe-qp report``: one self-contained HTML file from the project's result files.

Inputs (recognised by their content, not their names):

=============================  =============================================================
``compare --json``             ``{"meta": …, "results": [{formulation, solver, horizon, …}]}``
``study horizon`` JSON         ``{"rows": [{rpm, horizon, estimator, theta_err_deg, …}]}``
battery JSON                   ``python -m mhe_qp.scenarios.battery --out DIR`` writes
                               ``DIR/battery.json``: ``{"cases": […], "estimators": […]}``
``sweep`` folder               ``DIR`` with ``spec.json`` and ``runs/*.parquet`` (or its
                               ``summary.json``, or one run's Parquet file)
``bench-c --json``             ``{"rows": [{formulation, horizon, real, median_ns, …}]}``
=============================  =============================================================

A folder is searched for these (``*.json``, a sweep inside). The page has what was run,
the machine and versions, the fastest correct solver per horizon, accuracy against the
horizon, the battery table, robustness plots and C timings — each section only when its
input was given. Figures are embedded PNG (base64); the page loads nothing from the network.
Rendered from the Jinja2 templates in ``mhe_qp/report/templates``.
"""

from mhe_qp.report.build import ReportError, build_report, load_inputs, render_report

__all__ = ["ReportError", "build_report", "load_inputs", "render_report"]

"""``dsbench report`` and ``dsbench plot``: results and models for people to look at.

* :func:`build_report` (``dsbench report --results DIR -o OUT``) writes ``OUT/index.html``: one
  offline page with the leaderboard (sortable), the per-dataset table as a heat grid, each
  learner's field on each dataset, the UR5e outcome table and TCP paths, and links to every job's
  model file and parameters. Modules: :mod:`~dsbench.report.build` (the folder, written whole),
  :mod:`~dsbench.report.assets` (the pictures, in a process pool, reused across rebuilds),
  :mod:`~dsbench.report.tables` and :mod:`~dsbench.report.page` (the HTML), ``report.css`` and
  ``report.js`` (inlined).
* :func:`plot_model` (``dsbench plot -m MODEL``) draws one model file: :mod:`~dsbench.report.plot`,
  with the drawing in :mod:`~dsbench.report.plots`.
"""

from dsbench.report.build import build_report
from dsbench.report.plot import plot_model

__all__ = ["build_report", "plot_model"]

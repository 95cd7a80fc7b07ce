"""``dsbench figures``: every figure of the IL2S paper's experiments from tidy results and saved models.

Each figure is a function ``fig(ctx) -> matplotlib.figure.Figure`` in ``FIGURES``; ``ctx``
(:class:`dsbench.figures.context.FigureContext`) hands out results rows and fitted models, running
through the ordinary runner and its cache only the jobs that are missing.
"""

from dsbench.figures.lasa import FIGURES as _LASA
from dsbench.figures.ur5e import FIGURES as _UR5E

FIGURES = {**_LASA, **_UR5E}

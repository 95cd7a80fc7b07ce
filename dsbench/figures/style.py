"""One look for every figure: sizes, fonts, colours per learner."""

from __future__ import annotations

import contextlib

LEARNER_COLOURS = {"il2s": "#1b6ca8", "neum_gpr": "#d1495b", "clf_gmr": "#edae49", "seds": "#00798c",
                   "linear": "#6c757d"}
DEMO_COLOUR = "#9a9a9a"
REPRO_COLOUR = "#c0392b"

RC = {
    "figure.dpi": 110, "savefig.dpi": 150, "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9,
    "legend.fontsize": 8, "axes.spines.top": False, "axes.spines.right": False, "axes.grid": False,
    "lines.linewidth": 1.2, "savefig.bbox": "tight",
}


def colour(learner: str, i: int = 0) -> str:
    import matplotlib

    return LEARNER_COLOURS.get(learner, matplotlib.colormaps["tab10"](i % 10))


@contextlib.contextmanager
def style():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    with plt.rc_context(RC):
        yield plt

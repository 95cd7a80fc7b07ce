"""Write figures (PNG + PDF) and tables (Markdown + CSV) to the output folder, atomically."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd

from dsbench.figures.context import FigureContext
from dsbench.files import atomic_write


def _write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data))


def save_figure(fig, out: Path, name: str, dpi: float | None = None) -> list[Path]:
    paths = []
    for ext in ("png", "pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, **({"dpi": dpi} if dpi and ext == "png" else {}))
        path = out / f"{name}.{ext}"
        _write_bytes(path, buf.getvalue())
        paths.append(path)
    return paths


def save_table(table: pd.DataFrame, out: Path, name: str, title: str) -> list[Path]:
    from dsbench.leaderboard import fmt

    header = [str(c) for c in table.columns]
    rows = [[(fmt(v) if isinstance(v, float) else str(v)).replace("|", "\\|") for v in r]  # a cell's | is escaped
            for r in table.itertuples(index=False)]
    md = "\n".join([f"# {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                    *["| " + " | ".join(r) + " |" for r in rows], ""])
    md_path, csv_path = out / f"{name}.md", out / f"{name}.csv"
    _write_bytes(md_path, md.encode())
    _write_bytes(csv_path, table.to_csv(index=False).encode())
    return [md_path, csv_path]


def make_figures(names, *, out="figures", results="results/lasa", train=True, workers=1, progress=False,
                 overrides=None, executor=None, dpi: float | None = None, on_written=None, **context) -> list[Path]:
    """Make the named figures; ``context`` goes to :class:`FigureContext` (UR5e store, learner, starts...).

    First every job the figures need and the stores lack runs, in one batch per store on ``workers``
    processes (:meth:`FigureContext.prepare`); then each figure is drawn, in order, from the stores, and
    ``on_written(paths)`` is called with its files."""
    import matplotlib.pyplot as plt

    from dsbench.figures import FIGURES
    from dsbench.progress import Ticker

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = {name: FIGURES[name] for name in names}
    ctx = FigureContext(results, train=train, overrides=overrides, workers=workers, progress=progress,
                        executor=executor, **context)
    if train:
        ctx.prepare(figures)
    written = []
    for name, draw in figures.items():
        with Ticker(f"figures: making {name}", enabled=progress):  # the UR5e figures simulate, and that takes a while
            made = draw(ctx.for_figure(name))
            if isinstance(made, pd.DataFrame):
                paths = save_table(made, out, name, (draw.__doc__ or name).strip())
            else:
                paths = save_figure(made, out, name, dpi)
                plt.close(made)
        if on_written is not None:
            on_written(paths)
        written += paths
    return written

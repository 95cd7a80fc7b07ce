"""``dsbench plot -m MODEL [-d DATASET] [-o FILE] [--start x,y]``: one model file drawn alone.

Its vector field with streamlines, its Lyapunov level sets when the learner is certified, the
dataset's demonstrations and the protocol's reproductions, and with ``--start`` one rollout from
that state. A 2-D model is one panel; a 3-D or pose model shows the x-y, x-z and y-z planes
through the goal. The model file is read without executing anything in it (``load_model``).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from dsbench.errors import DsbenchError
from dsbench.files import atomic_write

FORMATS = (".png", ".svg", ".pdf")
GRID = 60


def dataset_of(model: Path) -> str | None:
    """The dataset of a model file that lies in a results store (``<store>/models/<sha>.npz``): that
    of the row pointing at it; None elsewhere."""
    import pandas as pd

    model = Path(model).resolve()
    root = model.parent.parent
    if model.parent.name != "models" or not (root / "rows").is_dir():
        return None
    wanted = f"models/{model.name}"
    for path in sorted((root / "rows").glob("*.parquet")):
        try:
            row = pd.read_parquet(path, columns=["model", "dataset"])
        except Exception:
            continue
        hit = row[row["model"] == wanted]
        if not hit.empty:
            return str(hit["dataset"].iloc[0])
    return None


def parse_start(text: str, dim: int) -> np.ndarray:
    try:
        start = np.array([float(v) for v in text.split(",")], dtype=float)
    except ValueError:
        raise DsbenchError(f"--start {text!r} is not a comma list of numbers (e.g. --start -150,20)") from None
    if start.size != dim or not np.all(np.isfinite(start)):
        raise DsbenchError(f"--start {text!r} has {start.size} finite values; the model's states have {dim}")
    return start


def output_path(out, model: Path) -> Path:
    path = Path(out) if out else Path(model.stem + ".png")
    if path.is_dir():
        raise DsbenchError(f"-o {out} is a folder; pass a file name ending in {', '.join(FORMATS)}")
    if path.suffix.lower() not in FORMATS:
        raise DsbenchError(f"-o {out}: unknown picture format {path.suffix or '(none)'!r}; use {', '.join(FORMATS)}")
    return path


def plot_model(model, dataset: str | None = None, out=None, *, start: str | None = None, grid: int = GRID,
               dpi: float = 150) -> dict:
    """Draw the model file ``model`` (see the module docstring); returns what was drawn."""
    from dsbench.learner import load_model
    from dsbench.report.plots import View, model_figure
    from dsbench.runner import load_dataset

    model = Path(model)
    path = output_path(out, model)
    learner = load_model(model)
    dim = int(learner.dim_)
    given = dataset
    dataset = dataset or dataset_of(model)
    if dataset is None and start is None:
        raise DsbenchError(f"model file {model} does not say which dataset it was fitted on; pass -d DATASET "
                           "(e.g. -d lasa/GShape) to draw its demos and reproductions, or --start to draw a rollout")
    demos = load_dataset(dataset) if dataset else None
    if demos is not None and demos.dim != dim:
        raise DsbenchError(f"model file {model} has dimension {dim} but dataset {dataset} has {demos.dim}"
                           + ("" if given else " (the store's row names it)"))
    x0 = parse_start(start, dim) if start is not None else None
    title = f"{learner.name or type(learner).__name__} on {demos.name if demos is not None else 'its field'}"
    fig, drawn = model_figure(View(learner, demos, start=x0, grid=grid, title=title))
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lower()[1:], dpi=dpi)
    import matplotlib.pyplot as plt

    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(buf.getvalue()))
    info = {"output": str(path), "learner": learner.name, "dataset": demos.name if demos is not None else None,
            "dim": dim, "certified": bool(getattr(learner, "certified", False)), "level_sets": drawn["level_sets"],
            "reproductions": len(drawn["reproductions"])}
    if drawn["rollout"] is not None:
        end = drawn["rollout"][-1]
        info["rollout"] = {"start": x0.tolist(), "end": end.tolist(), "steps": len(drawn["rollout"]) - 1,
                           "end_distance": float(np.linalg.norm(end))}
    return info

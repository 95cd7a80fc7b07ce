"""The report's images: what to draw (:class:`Asset`), drawing them in a process pool, and reusing
those a previous build of the same report already drew.

An asset's file name carries a hash of everything that shapes the picture (the model file,
which is content-hashed by the store, the dataset's data hash, the runs, the learner's code and
the drawing code), so a rebuild copies every unchanged picture from the old folder and draws
only the new ones. A field plot is one task; a UR5e path plot is one task per sim run (about 5 s
each), whose paths are then drawn together.
"""

from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import json
import multiprocessing
import shutil
from dataclasses import dataclass, field
from pathlib import Path

IMG_DIR = "img"
FULL_DPI = 110
THUMB_HEIGHT = 330  # px of a field's thumbnail (a 2-D field: 360 px wide, shown at about 270)
PATH_THUMB_WIDTH = 1100
FIELD_GRID = 40  # field samples per axis in the report (`dsbench plot` uses 60)
#: the sim time limit of the re-run task runs (None: the task's own); tests shorten it
SIM_TIME_LIMIT = None
PALETTE_COLOURS = 160  # PNGs are stored as palette images: a third of the bytes, no visible loss


@dataclass(frozen=True)
class Asset:
    """One picture of the report. ``kind`` "field" (a model on its dataset) or "paths" (the TCP
    paths of a row's UR5e runs, re-simulated: ``runs`` are its JSON run records)."""

    kind: str
    entry: str
    dataset: str  # as the row stores it (a registered name or a path)
    shown: str  # the dataset as tables show it
    model: str  # absolute path of the model file ('' when the row has none)
    seed: int
    key: str  # the row's key
    code: str = ""  # the row's code hashes (JSON): a learner changed since the row is a new picture
    runs: tuple = ()

    @functools.cached_property
    def name(self) -> str:
        ident = json.dumps([draw_version(), self.kind, self.entry, self.dataset, Path(self.model).name, self.seed,
                            self.code, list(self.runs), FIELD_GRID, SIM_TIME_LIMIT])
        slug = "".join(c if c.isalnum() or c in "-_" else "-" for c in f"{self.entry}-{self.shown}")[:60]
        return f"{self.kind}-{slug}-{hashlib.sha256(ident.encode()).hexdigest()[:12]}"

    @property
    def full(self) -> str:
        return f"{IMG_DIR}/{self.name}.png"

    @property
    def thumb(self) -> str:
        return f"{IMG_DIR}/{self.name}.thumb.png"


@functools.lru_cache(maxsize=None)
def draw_version() -> str:
    """Hash of the drawing code: a change to how pictures look redraws them all."""
    from dsbench import figures

    root = Path(__file__).resolve().parent
    files = [root / "plots.py", root / "assets.py", *sorted(Path(figures.__file__).parent.glob("*.py"))]
    h = hashlib.sha256()
    for f in files:
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


@dataclass
class Drawn:
    asset: Asset
    ok: bool
    error: str = ""
    note: str = ""  # e.g. "3 of 16 re-simulated runs ended otherwise than recorded"
    size: tuple = (0, 0)  # thumbnail (width, height)
    extra: dict = field(default_factory=dict)
    reused: bool = False  # copied from the previous build


# -- drawing (in worker processes) ------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _model(path: str):
    from dsbench.learner import load_model

    return load_model(path)


@functools.lru_cache(maxsize=8)
def _demos(name: str):
    from dsbench.runner import load_dataset

    return load_dataset(name)


def _save(fig, folder: Path, asset: Asset, thumb_width: int) -> tuple[int, int]:
    """The figure as a full-size PNG and a thumbnail (palette PNGs), the thumbnail ``thumb_width``
    wide or, with 0, ``THUMB_HEIGHT`` high; returns the thumbnail's size."""
    import matplotlib.pyplot as plt
    from PIL import Image

    fig.set_dpi(FULL_DPI)  # the pixels straight from the canvas: no PNG written and read back
    fig.canvas.draw()
    image = Image.frombuffer("RGBA", fig.canvas.get_width_height(), fig.canvas.buffer_rgba()).convert("RGB")
    plt.close(fig)
    (folder / asset.full).parent.mkdir(parents=True, exist_ok=True)
    # zlib's default level: optimize=True (level 9) costs a quarter of a picture's time for 5% of its bytes
    image.quantize(PALETTE_COLOURS, method=Image.Quantize.FASTOCTREE).save(folder / asset.full)
    # a field's thumbnail keeps one height (a 3-plane picture is wider), a path picture one width
    scale = min(1.0, thumb_width / image.width) if thumb_width else min(1.0, THUMB_HEIGHT / image.height)
    if scale < 1.0:
        image = image.resize((round(image.width * scale), round(image.height * scale)), Image.LANCZOS)
    image.quantize(PALETTE_COLOURS, method=Image.Quantize.FASTOCTREE).save(folder / asset.thumb)
    return image.size


def draw_field_asset(asset: Asset, folder: Path) -> Drawn:
    from dsbench.report.plots import View, model_figure

    learner, demos = _model(asset.model), _demos(asset.dataset)
    if int(learner.dim_) != demos.dim:
        raise ValueError(f"the model has dimension {learner.dim_}, the dataset {demos.dim}")
    fig, drawn = model_figure(View(learner, demos, grid=FIELD_GRID, fast=True, title=f"{asset.entry} on {asset.shown}"),
                              size=5.2)
    note = "" if drawn["level_sets"] or not getattr(learner, "certified", False) else "V not drawable here"
    return Drawn(asset, True, note=note, size=_save(fig, folder, asset, 0),
                 extra={"level_sets": drawn["level_sets"]})


def simulate_run(asset: Asset, index: int):
    """One sim run of a paths asset: its :class:`dsbench.report.plots.RunPath`."""
    from dsbench.report.plots import simulate_paths

    task = asset.dataset[: -len("-pose")] if asset.dataset.endswith("-pose") else asset.dataset
    return simulate_paths(task, _model(asset.model), [json.loads(asset.runs[index])], asset.seed, SIM_TIME_LIMIT)[0]


def draw_paths_asset(asset: Asset, paths, folder: Path) -> Drawn:
    from dsbench.report.plots import paths_figure

    ok = sum(p.outcome == "success" for p in paths)
    differ = sum(p.outcome != p.recorded for p in paths)
    title = f"{asset.entry} on {asset.shown}: {ok}/{len(paths)} runs succeed (goal frame; re-simulated from the model file)"
    fig = paths_figure(paths, title)
    note = f"{differ} of {len(paths)} re-simulated runs ended otherwise than the row records" if differ else ""
    return Drawn(asset, True, note=note, size=_save(fig, folder, asset, PATH_THUMB_WIDTH),
                 extra={"success": ok, "runs": len(paths)})


def _task(kind: str, asset: Asset, arg, folder: str):
    """What a worker runs: ("field", asset) → Drawn, ("run", asset, i) → RunPath; errors as text."""
    try:
        if kind == "field":
            return draw_field_asset(asset, Path(folder))
        if kind == "run":
            return simulate_run(asset, arg)
        if kind == "paths":
            return draw_paths_asset(asset, arg, Path(folder))
        raise ValueError(kind)
    except Exception as exc:  # one picture that fails is reported on the page, not a failed report
        return Drawn(asset, False, error=f"{type(exc).__name__}: {exc}".strip())


def _worker_init() -> None:
    """A worker leaves Ctrl-C to the parent (which stops the pool and removes the unfinished report),
    and imports what drawing needs (matplotlib, every installed learner) while the parent reads the store."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import importlib

    from dsbench import registry

    importlib.import_module("dsbench.report.plots")  # matplotlib and the figure layers

    for name in registry.learners().names():
        try:
            registry.learners().get(name)
        except Exception:  # a plugin that fails to import fails its pictures, with its error
            pass


def _noop() -> None:
    pass


def start_pool(workers: int):
    """``workers`` drawing processes, started now (their imports take seconds); None for one."""
    if workers <= 1:
        return None
    ctx = multiprocessing.get_context("spawn")  # not fork: the parent holds pyarrow's and torch's threads
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    for _ in range(workers):  # processes start on demand: one per task in flight
        pool.submit(_noop)
    return pool


# -- scheduling (in the parent) -----------------------------------------------------------------
def _reuse(asset: Asset, previous: Path | None, folder: Path) -> Drawn | None:
    if previous is None:
        return None
    meta = previous / IMG_DIR / f"{asset.name}.json"
    if not all((previous / p).is_file() for p in (asset.full, asset.thumb)) or not meta.is_file():
        return None
    try:
        info = json.loads(meta.read_text())
    except (OSError, ValueError):
        return None
    (folder / IMG_DIR).mkdir(parents=True, exist_ok=True)
    for p in (asset.full, asset.thumb):
        shutil.copy2(previous / p, folder / p)
    shutil.copy2(meta, folder / IMG_DIR / meta.name)
    return Drawn(asset, True, note=info.get("note", ""), size=tuple(info.get("size", (0, 0))), extra=info.get("extra", {}),
                 reused=True)


def _record(drawn: Drawn, folder: Path) -> None:
    """Beside each picture, what the page says about it, so that a rebuild can reuse both."""
    if drawn.ok:
        meta = {"note": drawn.note, "size": list(drawn.size), "extra": drawn.extra}
        (folder / IMG_DIR / f"{drawn.asset.name}.json").write_text(json.dumps(meta))


def _missing(asset: Asset) -> str | None:
    if not asset.model:
        return "the row has no model file"
    if not Path(asset.model).is_file():
        return f"model file {asset.model} is missing"
    if asset.kind == "paths" and not asset.runs:
        return "the row records no sim runs"
    return None


def draw_all(assets: list[Asset], folder: Path, *, previous: Path | None = None, workers: int = 1,
             progress: bool = True, pool=None) -> dict[str, Drawn]:
    """Every asset drawn (or reused from ``previous``) into ``folder``: {asset name: Drawn}; in
    ``pool`` (:func:`start_pool`, left running) or in a pool of ``workers`` started here."""
    from dsbench.progress import job_bar

    folder = Path(folder)
    (folder / IMG_DIR).mkdir(parents=True, exist_ok=True)
    done: dict[str, Drawn] = {}
    todo: list[Asset] = []
    for asset in dict.fromkeys(assets):
        why = _missing(asset)
        if why:
            done[asset.name] = Drawn(asset, False, error=why)
        elif (reused := _reuse(asset, previous, folder)) is not None:
            done[asset.name] = reused
        else:
            todo.append(asset)
    tasks = [("field", a, None) for a in todo if a.kind == "field"]
    tasks += [("run", a, i) for a in todo if a.kind == "paths" for i in range(len(a.runs))]
    paths: dict[str, list] = {a.name: [None] * len(a.runs) for a in todo if a.kind == "paths"}
    bar = job_bar(len(tasks) + len(paths), enabled=progress, unit="plot")

    def finished(kind: str, asset: Asset, arg, result) -> None:
        bar.update(1)
        if kind == "field":
            done[asset.name] = result
            _record(result, folder)
        elif isinstance(result, Drawn):  # a run that failed to simulate fails its picture
            done.setdefault(asset.name, result)
            if paths.pop(asset.name, None) is not None:
                bar.update(1)
        elif asset.name in paths:
            paths[asset.name][arg] = result
            if all(p is not None for p in paths[asset.name]):
                drawn = _task("paths", asset, paths.pop(asset.name), str(folder))
                done[asset.name] = drawn
                _record(drawn, folder)
                bar.update(1)

    # the slow sim runs first, so that the field plots fill the pool's gaps at the end
    tasks.sort(key=lambda t: t[0] != "run")
    try:
        own = pool is None and len(tasks) > 1 and workers > 1
        if own:
            pool = start_pool(min(workers, len(tasks)))
        if pool is not None and tasks:
            futures = {pool.submit(_task, *t, str(folder)): t for t in tasks}
            try:
                for fut in concurrent.futures.as_completed(futures):
                    finished(*futures[fut], fut.result())
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
        else:
            for t in tasks:
                finished(*t, _task(*t, str(folder)))
    finally:
        if own and pool is not None:
            pool.shutdown(wait=True)
        bar.close()
    return done

"""``dsbench report``: a results store → one folder holding ``index.html`` and what it shows.

The folder is written beside its final place and renamed into it at the end, so a failure or
Ctrl-C leaves the previous report (or nothing), never half of one; the pictures of the previous
report are reused where nothing that shapes them changed (:mod:`dsbench.report.assets`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from dsbench import leaderboard
from dsbench.errors import DsbenchError
from dsbench.files import _umask
from dsbench.report import assets as assets_mod
from dsbench.report.assets import Asset

MARKER = ".dsbench-report"  # in every report folder: what may be replaced by a rebuild


@dataclass
class ReportInfo:
    out: Path
    seconds: float
    bytes: int
    pictures: int
    failed_pictures: int
    reused: int = 0

    def line(self) -> str:
        reused = f" ({self.reused} reused from the previous build)" if self.reused else ""
        failed = f", {self.failed_pictures} could not be drawn (the page says why)" if self.failed_pictures else ""
        return (f"wrote {self.out / 'index.html'}: {self.pictures} pictures{reused}{failed}, "
                f"{self.bytes / 1e6:.1f} MB in all, {self.seconds:.1f} s")


def check_out(out: Path) -> None:
    """Refuse an -o that is a file, or a folder of other things (a rebuild replaces the folder)."""
    if out.exists() and not out.is_dir():
        raise DsbenchError(f"-o {out} is a file; pass a folder for the report (it is created if missing)")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise DsbenchError(f"-o {out} is a folder that holds other files, not a dsbench report; "
                           "pass a new or empty folder (a rebuild replaces the whole folder)")
    parent = out.resolve().parent
    if not parent.is_dir():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DsbenchError(f"-o {out}: cannot create {parent} ({exc.strerror or exc})") from None
    if not os.access(parent, os.W_OK):
        raise DsbenchError(f"-o {out}: cannot write in {parent}; pass a folder you can write to")


def check_results(results) -> None:
    """Refuse at once a --results that is not a store with rows (before any work starts)."""
    root = Path(results)
    if not root.exists():
        raise DsbenchError(f"--results {results} does not exist (run `dsbench run --results {results}` first)")
    if not root.is_dir():
        raise DsbenchError(f"--results {results} is a file; pass the results folder that `dsbench run` wrote")
    if not any((root / "rows").glob("*.parquet")):
        raise DsbenchError(f"no results in {results} (no rows/*.parquet: run `dsbench run --results {results}` first)")


def newest_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The leaderboard's rows (:func:`dsbench.leaderboard.latest`), keeping the dataset as stored
    (``dataset_id``, to load it) beside the short name tables show."""
    df = df.copy()
    df["dataset_id"] = df["dataset"]
    rows = leaderboard.latest(df)
    rows["entry"] = [leaderboard.entry_label(l, p) for l, p in zip(rows["learner"], rows["params"])]
    if "fold" not in rows.columns:
        rows["fold"] = -1
    return rows


def shown_entries(rows: pd.DataFrame, table: pd.DataFrame) -> dict[str, str]:
    """{learner: the entry whose pictures the report shows}: its default parameters when it has an
    ok row with them, else its best parameter set; learners in leaderboard order."""
    ok = rows[rows["status"] == "ok"]
    out = {}
    for learner in dict.fromkeys(table["learner"]):
        mine = ok[ok["learner"] == learner]
        if mine.empty:
            continue
        defaults = mine[mine["params"].isin(["{}", ""])]
        out[learner] = defaults["entry"].iloc[0] if not defaults.empty else \
            table[(table["learner"] == learner) & table["best"]]["entry"].iloc[0]
    return out


def first_seed_rows(rows: pd.DataFrame, entries: dict[str, str]) -> pd.DataFrame:
    """Per (shown entry, dataset): the ok row of the first seed (and first fold)."""
    ok = rows[(rows["status"] == "ok") & rows["entry"].isin(set(entries.values()))]
    ok = ok.sort_values(["seed", "fold"], kind="stable")
    return ok.drop_duplicates(["entry", "dataset"], keep="first")


def _model_path(store_root: Path, model) -> str:
    return str((store_root / model).resolve()) if isinstance(model, str) and model else ""


def plan_assets(rows: pd.DataFrame, table: pd.DataFrame, store_root: Path, *, fields: bool, sim: bool):
    """The pictures: a field per (learner, dataset) and, on UR5e rows, the TCP paths of its runs."""
    entries = shown_entries(rows, table)
    chosen = first_seed_rows(rows, entries)
    field_assets, path_assets = {}, {}
    for _, r in chosen.iterrows():
        common = dict(entry=r["entry"], dataset=r["dataset_id"], shown=r["dataset"],
                      model=_model_path(store_root, r.get("model", "")), seed=int(r["seed"]), key=r["key"],
                      code=str(r.get("code", "")))
        if fields:
            field_assets[(r["entry"], r["dataset"])] = Asset("field", **common)
        runs = json.loads(r["runs"]) if isinstance(r.get("runs"), str) and r["runs"] else []
        if sim and runs:
            recs = tuple(json.dumps({"start": x["start"], "condition": x["condition"], "outcome": x.get("outcome", "")},
                                    sort_keys=True) for x in runs)
            path_assets[(r["entry"], r["dataset"])] = Asset("paths", **common, runs=recs)
    return entries, chosen, field_assets, path_assets


def _swap_in(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp`` with renames only (the old report is removed after the new is in)."""
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    try:
        os.replace(tmp, out)
    except BaseException:
        if old is not None:
            os.replace(old, out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def folder_size(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def build_report(results, out, *, command: str = "dsbench report", datasets=None, protocol=None, numerics=None,
                 workers: int = 1, progress: bool = True, fields: bool = True, sim: bool = True,
                 log=None) -> ReportInfo:
    """Write the report of the store ``results`` to the folder ``out`` (see the module docstring)."""
    t0 = time.perf_counter()
    out = Path(out)
    check_out(out)
    check_results(results)
    _remove_leftovers(out)
    with _terminate_as_interrupt():
        # a first build starts its drawing processes now: they import matplotlib and the learners while this one
        # reads the store; a rebuild, which may have nothing to draw, starts them only for what it draws
        first = not (out / MARKER).exists()
        pool = assets_mod.start_pool(workers) if (fields or sim) and first else None
        try:
            return _build(results, out, t0, pool, command=command, datasets=datasets, protocol=protocol,
                          numerics=numerics, workers=workers, progress=progress, fields=fields, sim=sim, log=log)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)


def _remove_leftovers(out: Path, age_s: float = 3600.0) -> None:
    """Temporary folders of builds of ``out`` killed outright (SIGKILL) over an hour ago."""
    for p in out.resolve().parent.glob(f".{out.name}.*"):
        try:
            if p.is_dir() and (".tmp-" in p.name or ".old-" in p.name) and time.time() - p.stat().st_mtime > age_s:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (a CI job cancelled, a `kill`) stops a build as Ctrl-C does: the pool stopped, the
    unfinished folder removed, the previous report left whole."""
    def stop(signum, frame):
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, stop)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _build(results, out: Path, t0: float, pool, *, command, datasets, protocol, numerics, workers, progress, fields,
           sim, log) -> ReportInfo:
    from dsbench.report.page import render_page

    df, notes = leaderboard.load_rows(results, datasets, protocol, numerics)
    store_root = Path(results).resolve()
    metrics = list(leaderboard.default_metrics(df))
    table, units = leaderboard.summary(df, metrics)  # refuses a store mixing protocols, as the leaderboard does
    rows = newest_rows(df)
    entries, chosen, field_assets, path_assets = plan_assets(rows, table, store_root, fields=fields, sim=sim)
    previous = out if (out / MARKER).exists() else None
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.resolve().parent))
    try:
        if log:
            log(f"dsbench report: {len(rows)} jobs of {rows['entry'].nunique()} entries on "
                f"{rows['dataset'].nunique()} datasets; {len(field_assets)} field and {len(path_assets)} path pictures "
                f"({sum(len(a.runs) for a in path_assets.values())} sim runs to re-run) → {out}")
        drawn = assets_mod.draw_all([*field_assets.values(), *path_assets.values()], tmp, previous=previous,
                                    workers=workers, progress=progress, pool=pool)
        page = render_page(df=df, rows=rows, table=table, units=units, metrics=metrics, entries=entries,
                           chosen=chosen, field_assets=field_assets, path_assets=path_assets, drawn=drawn,
                           out=out.resolve(), store_root=store_root, results_arg=str(results), command=command,
                           folder=tmp, sim=sim, fields=fields, notes=notes)
        (tmp / "index.html").write_text(page, encoding="utf-8")
        (tmp / MARKER).write_text("made by dsbench report; a rebuild replaces this folder\n")
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp made it private (dsbench.files._umask: the umask, read safely)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    failed = sum(not d.ok for d in drawn.values())
    reused = sum(d.reused for d in drawn.values())
    return ReportInfo(out, time.perf_counter() - t0, folder_size(out), len(drawn), failed, reused)

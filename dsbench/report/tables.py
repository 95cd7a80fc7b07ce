"""The report's tables as HTML, from the leaderboard's own functions (:mod:`dsbench.leaderboard`):
the same numbers as ``dsbench leaderboard``, sortable in the browser.

Every sortable cell carries its sort key in ``data-v`` (a number, or text); a cell without one
(no value) sorts last either way. ``report.js`` does the sorting.
"""

from __future__ import annotations

import html
import math
import re

import numpy as np
import pandas as pd

from dsbench import leaderboard
from dsbench.files import json_text
from dsbench.leaderboard import evaluator_of, fmt, n_datasets


def esc(text) -> str:
    return html.escape(str(text), quote=True)


def inline_md(text: str) -> str:
    """The leaderboard's one-line markdown (``**bold**``, `` `code` ``) as HTML, everything else escaped."""
    out = esc(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", out)


def _finite(value) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(float(value))


def _shown(value) -> bool:
    """A metric value to show: finite, or ±inf (a diverged reproduction scores inf); not NaN."""
    return isinstance(value, (int, float, np.floating, np.integer)) and not math.isnan(float(value))


def _key(value) -> str:
    """A sort key as the page's script reads it (JavaScript's parseFloat: ``Infinity``, not ``inf``)."""
    if isinstance(value, (int, float, np.number)):
        v = float(value)
        return ("Infinity" if v > 0 else "-Infinity") if math.isinf(v) else repr(v)
    return str(value)


def td(content: str, sort=None, cls: str = "", title: str = "", style: str = "") -> str:
    """A cell; ``sort`` its sort key (None or NaN: no value, sorted last either way)."""
    attrs = ""
    if sort is not None and not (isinstance(sort, float) and math.isnan(sort)):
        attrs += f' data-v="{esc(_key(sort))}"'
    attrs += f' class="{cls}"' if cls else ""
    attrs += f' title="{esc(title)}"' if title else ""
    attrs += f' style="{style}"' if style else ""
    return f"<td{attrs}>{content}</td>"


def th(label: str, kind: str = "num", title: str = "", cls: str = "") -> str:
    attrs = f' data-type="{kind}"' + (f' title="{esc(title)}"' if title else "") + (f' class="{cls}"' if cls else "")
    return f'<th{attrs} tabindex="0" aria-sort="none">{label}</th>'


def html_table(header: list[str], rows: list[str], *, cls: str = "", tid: str = "") -> str:
    ident = f' id="{tid}"' if tid else ""
    return (f'<div class="scroll"><table class="sortable {cls}"{ident}>'
            f"<thead><tr>{''.join(header)}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>")


def metric_title(metric: str, unit: str) -> str:
    ev = evaluator_of(metric)
    better = "higher" if getattr(ev, "higher_is_better", False) else "lower"
    desc = getattr(ev, "description", "") or metric
    return f"{desc} ({unit}; {better} is better)" if unit else f"{desc} ({better} is better)"


def _rank_badge(rank, tied: bool) -> str:
    if not _finite(rank):
        return ""
    r = int(rank)
    cls = "rk r1" if r == 1 else "rk"
    return f'<span class="{cls}" title="rank{" (tied)" if tied else ""}">{"=" if tied else ""}{r}</span>'


def leaderboard_table(table: pd.DataFrame, units: dict, metrics: list[str]) -> str:
    """One row per entry, sortable by any column: position, learner, mean rank, jobs, each metric's
    mean ± std (or [95% interval]) with its rank, and the parameters of the entry."""
    intervals = bool(table.attrs.get("intervals"))
    several = table["learner"].value_counts()
    header = [th("#", title="position by mean rank"), th("learner", "text"),
              th("mean rank", title="mean of the accuracy ranks (timings excluded)"),
              th("ok jobs", title="jobs with an ok row / all jobs"), th("failed", title="failed jobs (see Failures)"),
              th("seeds")]
    for m in metrics:
        unit = units.get(m, "")
        arrow = "↑" if getattr(evaluator_of(m), "higher_is_better", False) else "↓"
        label = f'{esc(m)} <span class="unit">{esc(unit)}</span> <span class="dir">{arrow}</span>'
        header.append(th(label, title=metric_title(m, unit), cls="metric"))
    header.append(th("parameters", "text", title="the overrides of this entry (defaults otherwise)"))
    rows = []
    for pos, (_, r) in enumerate(table.iterrows(), 1):
        ok = int(r["jobs"]) - int(r["failed"])
        badges = ""
        if r["best"] and several.get(r["learner"], 0) > 1:
            badges += ' <span class="tag best" title="the best parameter set of this learner">★ best</span>'
        if r.get("reference", False):
            badges += ' <span class="tag ref" title="a reference that proves the tasks solvable: never ranked">reference</span>'
        if r.get("partial", False):
            badges += (' <span class="tag ref" title="fewer datasets than an interval needs: listed, not ranked">'
                       f'{n_datasets(r["datasets"])}, not ranked</span>')
        cells = [td(str(pos), pos, "num pos"),
                 td(f'<span class="entry">{esc(r["entry"])}</span>{badges}', r["entry"], "name"),
                 td(fmt(r["mean_rank"]), r["mean_rank"], "num"),
                 td(f"{ok}/{int(r['jobs'])}", ok, "num"),
                 td(f'<a href="#failures">{int(r["failed"])}</a>' if r["failed"] else "0", int(r["failed"]),
                    "num bad" if r["failed"] else "num"),
                 td(str(int(r["seeds"])), int(r["seeds"]), "num")]
        for m in metrics:
            mean, std = r[m], r[f"{m}_std"]
            tied = bool(r.get(f"tie_{m}", False))
            spread = (f'<span class="sd">[{fmt(r[m + "_lo"])}, {fmt(r[m + "_hi"])}]</span>'
                      if intervals and _finite(r.get(f"{m}_lo")) else f'<span class="sd">± {fmt(std)}</span>')
            body = (f'<span class="v">{fmt(mean)}</span>{_rank_badge(r.get("rank_" + m), tied)}<br>{spread}'
                    if _shown(mean) else '<span class="na">–</span>')
            cls = "num metric" + (" top" if _finite(r.get("rank_" + m)) and int(r["rank_" + m]) == 1 else "")
            cells.append(td(body, mean if _shown(mean) else None, cls))
        params = r["entry"][len(r["learner"]):].strip("[]") or "defaults"
        cells.append(td(f"<code>{esc(params)}</code>", params, "params"))
        rows.append(f"<tr>{''.join(cells)}</tr>")
    return html_table(header, rows, cls="leaderboard", tid="leaderboard-table")


def heat(value: float, best: float, higher: bool, unit: str) -> float:
    """How far a cell is from its row's best, 0 (the best) to 1 (four times worse, or none of a
    fraction): the heat colour's position."""
    if not (_finite(value) and _finite(best)):
        return 1.0 if isinstance(value, float) and math.isinf(value) else float("nan")
    if higher:
        if unit == "fraction" or best <= 0:
            return float(np.clip(best - value, 0, 1))
        return float(np.clip(1 - value / best, 0, 1))
    if best <= 0:
        return 0.0 if value <= best else 1.0
    return float(np.clip(math.log(max(value, best) / best) / math.log(4.0), 0, 1))


def heat_colour(t: float) -> str:
    """A pale background from green (0) through yellow to red (1); grey for no value."""
    if not math.isfinite(t):
        return "background:#f1f1f1"
    stops = [(0.0, (198, 232, 201)), (0.5, (253, 236, 170)), (1.0, (244, 180, 170))]
    for (t0, c0), (t1, c1) in zip(stops, stops[1:]):
        if t <= t1:
            f = (t - t0) / (t1 - t0)
            c = [round(a + f * (b - a)) for a, b in zip(c0, c1)]
            return f"background:rgb({c[0]},{c[1]},{c[2]})"
    return "background:rgb(244,180,170)"


def per_dataset_table(detail: pd.DataFrame, entries: list[str], metric: str, unit: str) -> str:
    """Datasets × entries, each cell mean ± std, coloured by its distance to the best of its row."""
    higher = getattr(evaluator_of(metric), "higher_is_better", False)
    entries = [e for e in entries if e in detail.columns]
    header = [th("dataset", "text")] + [th(esc(e), title=f"{metric} of {e}") for e in entries]
    header.append(th("best", "text", title="the entry with the best mean on this dataset"))
    rows = []
    for ds, row in detail.iterrows():
        means = {e: row[e][0] for e in entries if isinstance(row[e], tuple) and _finite(row[e][0])}
        best_e = (max if higher else min)(means, key=means.get) if means else None
        best = means.get(best_e, float("nan"))
        cells = [td(f'<span class="ds">{esc(ds)}</span>', ds, "name")]
        for e in entries:
            c = row[e]
            if not isinstance(c, tuple):
                cells.append(td('<span class="na">–</span>', None, "num", style=heat_colour(float("nan"))))
                continue
            mean, std = c
            style = heat_colour(heat(mean, best, higher, unit))
            cls = "num heat" + (" top" if e == best_e else "")
            cells.append(td(f'<span class="v">{fmt(mean)}</span> <span class="sd">± {fmt(std)}</span>',
                            mean if _finite(mean) else None, cls, f"{e} on {ds}: {fmt(mean)} ± {fmt(std)} {unit}", style))
        cells.append(td(esc(best_e or "–"), best_e or "", "name"))
        rows.append(f"<tr>{''.join(cells)}</tr>")
    return html_table(header, rows, cls="heatgrid", tid=f"per-dataset-{metric}")


def outcome_table(runs: pd.DataFrame) -> str:
    """Per learner, dataset and condition: how many runs ended in each outcome, and why they failed."""
    header = [th("learner", "text"), th("dataset", "text"), th("condition", "text"), th("runs"),
              *[th(esc(c.replace("_", " "))) for c in leaderboard.OUTCOME_COLUMNS], th("why runs failed", "text")]
    rows = []
    for _, r in runs.iterrows():
        cells = [td(esc(r["entry"]), r["entry"], "name"), td(esc(r["dataset"]), r["dataset"]),
                 td(esc(r["condition"]), r["condition"]), td(str(r["runs"]), int(r["runs"]), "num")]
        for c in leaderboard.OUTCOME_COLUMNS:
            n = int(r[c])
            if c == "success":
                frac = n / max(int(r["runs"]), 1)
                style = heat_colour(1 - frac)
                cells.append(td(f"{n}", n, "num heat", f"{n} of {r['runs']} runs succeed", style))
            else:
                cells.append(td(str(n) if n else '<span class="zero">0</span>', n, "num bad" if n else "num"))
        cells.append(td(esc(r["reasons"] or "–"), r["reasons"] or "", "reasons"))
        rows.append(f"<tr>{''.join(cells)}</tr>")
    return html_table(header, rows, cls="outcomes", tid="outcomes-table")


def jobs_table(rows: list[dict], metric: str, unit: str) -> str:
    """Every job (the newest row of each): links to its model file and to its parameters and provenance."""
    header = [th("learner", "text"), th("dataset", "text"), th("seed"), th("status", "text"),
              th(f'{esc(metric)} <span class="unit">{esc(unit)}</span>', title=metric_title(metric, unit)),
              th("time", title="wall time of the job, fit and evaluation (s)"), th("date", "text"),
              th("model", "text"), th("job", "text", title="parameters (all of them), versions, provenance (JSON)")]
    out = []
    for r in rows:
        status = ('<span class="tag ok">ok</span>' if r["status"] == "ok"
                  else f'<a class="tag fail" href="#failures" title="{esc(r["error"])}">failed</a>')
        model = (f'<a href="{esc(r["model_href"])}" download>npz</a>' if r["model_href"]
                 else ('<span class="na" title="the model file is missing from the store">missing</span>'
                       if r["model"] else '<span class="na">–</span>'))
        v = r["value"]
        out.append("<tr>" + "".join([
            td(esc(r["entry"]), r["entry"], "name"), td(esc(r["dataset"]), r["dataset"]),
            td(str(r["seed"]) + (f' <span class="fold">fold {r["fold"]}</span>' if r.get("fold", -1) >= 0 else ""),
               r["seed"], "num"),
            td(status, r["status"]),
            td(fmt(v) if v is not None else "–", v if _finite(v) else None, "num"),
            td(fmt(r["duration_s"]), r["duration_s"], "num"), td(esc(r["date"][:19].replace("T", " ")), r["date"]),
            td(model, r["model"]), td(f'<a href="{esc(r["job_href"])}">params</a>', r["key"]),
        ]) + "</tr>")
    return html_table(header, out, cls="jobs", tid="jobs-table")


def failures_table(rows: list[dict]) -> str:
    header = [th("learner", "text"), th("dataset", "text"), th("seed"), th("why it failed", "text"), th("time"),
              th("date", "text"), th("job", "text")]
    out = []
    for r in rows:
        out.append("<tr>" + "".join([
            td(esc(r["entry"]), r["entry"], "name"), td(esc(r["dataset"]), r["dataset"]), td(str(r["seed"]), r["seed"], "num"),
            td(f'<pre class="err">{esc(r["error"] or "no error recorded")}</pre>', r["error"]),
            td(fmt(r["duration_s"]), r["duration_s"], "num"), td(esc(r["date"][:19].replace("T", " ")), r["date"]),
            td(f'<a href="{esc(r["job_href"])}">params</a>', r["key"]),
        ]) + "</tr>")
    return html_table(header, out, cls="failures", tid="failures-table")


def as_json(obj) -> str:
    """JSON for the job files: NaN and ±inf become null, anything else unknown its str."""
    return json_text(obj, default=str)

"""The report page: one HTML file with its style and script inline, the pictures beside it
(``img/``) and one JSON file per job (``jobs/``); nothing is fetched from the network."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from dsbench import __version__, leaderboard, provenance
from dsbench.leaderboard import fmt
from dsbench.report import tables
from dsbench.report.tables import esc, inline_md

HERE = Path(__file__).resolve().parent


def _static(name: str) -> str:
    return (HERE / name).read_text(encoding="utf-8")


def _relhref(target: Path, out: Path) -> str:
    """A link from the page (in ``out``) to a file elsewhere (the results store's model files)."""
    return Path(os.path.relpath(target, out)).as_posix()


def _versions(df: pd.DataFrame) -> dict[str, list[str]]:
    found: dict[str, set] = {}
    for text in df["versions"].dropna().unique() if "versions" in df else []:
        try:
            for dist, version in json.loads(text).items():
                found.setdefault(dist, set()).add(str(version))
        except ValueError:
            continue
    return {d: sorted(v) for d, v in sorted(found.items(), key=lambda kv: (kv[0] != "dsbench", kv[0]))}


def _installed_plugins() -> str:
    from dsbench.plugins import plugin_infos

    return ", ".join(f"{i.name} {i.version}" for i in plugin_infos().values() if not i.builtin) or "none"


def header(df: pd.DataFrame, rows: pd.DataFrame, *, command: str, results_arg: str, notes=()) -> str:
    """Where every number comes from: the command, versions, revisions, machines, protocol, dates, and
    ``notes`` on the stale rows left out (:func:`dsbench.leaderboard.load_rows`)."""
    versions = _versions(df)
    made_with = "; ".join(f"{d} {', '.join(v)}" for d, v in versions.items()) or "unknown"
    dates = sorted(d for d in df["date"].dropna().astype(str) if d)
    span = f"{dates[0][:10]} – {dates[-1][:10]}" if dates else "unknown"
    items = [
        ("command", f"<code>{esc(command)}</code>"),
        ("results", f"<code>{esc(results_arg)}</code>: {len(rows)} jobs ({int((rows['status'] == 'ok').sum())} ok, "
                    f"{int((rows['status'] != 'ok').sum())} failed) of {rows['entry'].nunique()} entries on "
                    f"{rows['dataset'].nunique()} datasets"
                    + (f"; {len(df) - len(rows)} older rows superseded by reruns" if len(df) > len(rows) else "")),
        ("rows made with", esc(made_with)),
        ("git revision", esc(", ".join(sorted(df["git"].dropna().astype(str).unique())) or "unknown")
         + f' <span class="muted">(this report: {esc(provenance.git_revision())})</span>'),
        ("machine", "<br>".join(esc(m) for m in sorted(df["machine"].dropna().astype(str).unique())) or "unknown"),
        ("protocol", ", ".join(f'<a href="#protocol">{esc(p)}</a>' for p in sorted(df["protocol"].dropna().astype(str).unique()))),
        ("dates", f"rows written {esc(span)}; report made {esc(provenance.now())}"),
        ("report by", f"dsbench {esc(__version__)}; plugins installed: {esc(_installed_plugins())}"),
        *(("cache check", inline_md(n)) for n in notes),
    ]
    dl = "".join(f"<dt>{k}</dt><dd>{v}</dd>" for k, v in items)
    return f'<dl class="prov">{dl}</dl>'


def _nav(sections: list[tuple[str, str]]) -> str:
    links = "".join(f'<a href="#{sid}">{esc(title)}</a>' for sid, title in sections)
    return f'<nav class="toc">{links}</nav>'


def _section(sid: str, title: str, body: str, intro: str = "") -> str:
    intro = f'<p class="intro">{intro}</p>' if intro else ""
    return f'<section id="{sid}"><h2><a class="anchor" href="#{sid}">{esc(title)}</a></h2>{intro}{body}</section>'


def _picture(drawn, asset, *, caption: str, links: str, cls: str = "") -> str:
    if drawn is None or not drawn.ok:
        why = esc(drawn.error if drawn is not None else "not drawn")
        return (f'<figure class="tile missing {cls}"><div class="nopic" title="{why}">no picture<br>'
                f'<small>{why}</small></div><figcaption>{caption}{links}</figcaption></figure>')
    w, h = drawn.size if drawn.size and drawn.size[0] else (0, 0)
    dims = f' width="{w}" height="{h}"' if w else ""
    note = f'<span class="note">{esc(drawn.note)}</span>' if drawn.note else ""
    return (f'<figure class="tile {cls}"><a class="zoom" href="{esc(asset.full)}" data-caption="{esc(caption)}">'
            f'<img src="{esc(asset.thumb)}" alt="{esc(caption)}" loading="lazy" decoding="async"{dims}></a>'
            f"<figcaption>{esc(caption)}{links}{note}</figcaption></figure>")


def _row_links(r, out: Path, store_root: Path) -> str:
    parts = []
    model = r.get("model", "")
    if isinstance(model, str) and model and (store_root / model).is_file():
        parts.append(f'<a href="{esc(_relhref(store_root / model, out))}" download>model</a>')
    parts.append(f'<a href="jobs/{esc(r["key"])}.json">params</a>')
    return f'<span class="links">{" · ".join(parts)}</span>'


def gallery(chosen: pd.DataFrame, entries: dict, field_assets: dict, drawn: dict, *, out: Path, store_root: Path,
            detail: str, unit: str) -> str:
    """Datasets down, learners across: each model's field, level sets, demos and reproductions."""
    shown = list(entries.values())
    by_key = {(r["entry"], r["dataset"]): r for _, r in chosen.iterrows()}
    datasets = sorted({d for _, d in field_assets})
    head = '<div class="ghead"><div></div>' + "".join(f'<div class="gcol">{esc(e)}</div>' for e in shown) + "</div>"
    body = []
    for ds in datasets:
        cells = [f'<div class="grow-label">{esc(ds)}</div>']
        for e in shown:
            asset = field_assets.get((e, ds))
            if asset is None:
                cells.append('<div class="tile empty">no ok row</div>')
                continue
            r = by_key[(e, ds)]
            value = r.get(detail)
            metric = f"{detail} {fmt(value)} {unit}".strip() if value is not None else ""
            fold = f", fold {r['fold']}" if r.get("fold", -1) >= 0 else ""
            caption = f"{e} on {ds} (seed {r['seed']}{fold}): {metric}"
            cells.append(_picture(drawn.get(asset.name), asset, caption=caption, links=_row_links(r, out, store_root)))
        body.append(f'<div class="grow">{"".join(cells)}</div>')
    style = f'style="--cols:{len(shown)}"'
    return f'<div class="gallery" {style}>{head}{"".join(body)}</div>'


def paths_gallery(chosen: pd.DataFrame, entries: dict, path_assets: dict, drawn: dict, *, out: Path,
                  store_root: Path) -> str:
    by_key = {(r["entry"], r["dataset"]): r for _, r in chosen.iterrows()}
    parts = []
    for e in entries.values():
        mine = sorted((ds, a) for (entry, ds), a in path_assets.items() if entry == e)
        if not mine:
            continue
        figs = []
        for ds, asset in mine:
            r = by_key[(e, ds)]
            runs = json.loads(r["runs"])
            ok = sum(x.get("outcome") == "success" for x in runs)
            caption = f"{e} on {ds}: {ok}/{len(runs)} runs succeed (recorded)"
            figs.append(_picture(drawn.get(asset.name), asset, caption=caption, links=_row_links(r, out, store_root),
                                 cls="wide"))
        parts.append(f'<h3 id="paths-{esc(e)}">{esc(e)}</h3><div class="wides">{"".join(figs)}</div>')
    return "".join(parts)


def _job_records(rows: pd.DataFrame, metric: str, out: Path, store_root: Path, folder: Path) -> list[dict]:
    """One record per job for the tables, and its JSON file under ``jobs/``."""
    (folder / "jobs").mkdir(exist_ok=True)
    skip = {"values", "runs", "units", "dataset_id", "entry"}
    records = []
    ordered = rows.sort_values(["entry", "dataset", "seed", "fold"], kind="stable")
    for _, r in ordered.iterrows():
        model = r.get("model", "") if isinstance(r.get("model", ""), str) else ""
        exists = bool(model) and (store_root / model).is_file()
        rec = {"key": r["key"], "entry": r["entry"], "learner": r["learner"], "dataset": r["dataset"],
               "seed": int(r["seed"]), "fold": int(r.get("fold", -1)), "status": r["status"],
               "error": str(r.get("error", "") or ""), "duration_s": float(r.get("duration_s", float("nan"))),
               "date": str(r.get("date", "")), "model": model,
               "model_href": _relhref(store_root / model, out) if exists else "",
               "job_href": f"jobs/{r['key']}.json",
               "value": float(r[metric]) if metric in r and pd.notna(r[metric]) else None}
        records.append(rec)
        # the row as the store holds it, less the per-demo values and the metrics of other kinds of rows (NaN)
        doc = {k: (json.loads(v) if k in ("params", "params_full", "versions", "code") and isinstance(v, str) and v else v)
               for k, v in r.items() if k not in skip and not (isinstance(v, float) and np.isnan(v))}
        doc["dataset"] = r["dataset_id"]
        doc["units"] = json.loads(r["units"]) if isinstance(r.get("units"), str) and r["units"] else {}
        doc["model_file"] = str(store_root / model) if model else ""
        (folder / "jobs" / f"{r['key']}.json").write_text(tables.as_json(doc), encoding="utf-8")
    return records


def table_sections(df, table, units, metrics, detail: str) -> list[tuple[str, str, str, str]]:
    """(id, title, body, intro) of the leaderboard, the per-dataset heat grid and the UR5e outcome
    table: the report's tables, and all of ``tables_page``."""
    unit = units.get(detail, "")
    sections = []
    # the leaderboard, with what a reader needs before the numbers
    notes = list(leaderboard.context_lines(df, table)) if hasattr(leaderboard, "context_lines") else []
    note = leaderboard.coverage_note(df)
    if note:
        notes.append(f"**Note:** {note}")
    test = leaderboard.paired_top_two(df, table, detail) if hasattr(leaderboard, "paired_top_two") else None
    spread = ("its 95% bootstrap interval over datasets [low, high]" if table.attrs.get("intervals")
              else "± its std")
    how = (f"Each cell: the mean over every demo of every dataset and seed (per-demo metrics) or over jobs, {spread}, "
           "and its rank (1 is best, =k a tie). Click a column header to sort by it. <code>mean rank</code> averages "
           "the accuracy ranks (timings excluded); ↓ lower is better, ↑ higher; ★ marks each learner's best "
           "parameter set when it has several.")
    lb = (tables.leaderboard_table(table, units, metrics)
          + "".join(f'<p class="note-line">{inline_md(n)}</p>' for n in notes)
          + (f'<p class="note-line">{inline_md(leaderboard.paired_line(test))}</p>' if test else ""))
    sections.append(("leaderboard", "Leaderboard", lb, how))

    per = leaderboard.per_dataset(df, detail) if detail in table.columns else pd.DataFrame()
    if not per.empty:
        sections.append((
            "per-dataset", f"{detail} per dataset",
            tables.per_dataset_table(per, list(table["entry"]), detail, unit)
            + '<p class="legend"><span class="sw" style="background:rgb(198,232,201)"></span>best of its row '
              '<span class="sw" style="background:rgb(253,236,170)"></span>2× <span class="sw" '
              'style="background:rgb(244,180,170)"></span>4× or worse (a fraction: its distance to the best)</p>',
            f"mean ± std of <code>{esc(detail)}</code> ({esc(unit)}) over the demos and seeds of each dataset, "
            "coloured by the distance to the best of its row."))

    runs = leaderboard.outcomes(df)
    if not runs.empty:
        sections.append(("outcomes", "Task run outcomes", tables.outcome_table(runs),
                         "How each UR5e sim run ended, per learner, dataset and condition: success, collision (contact: "
                         "the controller's protective stop), guard stop (the kinematic guard: singularity or joint end "
                         "ahead), joint limit, time-out, or error; with the reasons of the failures."))
    return sections


def document(title: str, head: str, sections, footer: str) -> str:
    """The page around the sections: header band, sticky contents, style and script inline."""
    body = "".join(_section(sid, t, b, i) for sid, t, b, i in sections)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="dsbench {esc(__version__)}">
<title>{esc(title)}</title>
<link rel="icon" href="data:,">
<style>{_static("report.css")}</style>
</head><body>
<header class="top"><div class="wrap"><h1>{esc(title)}</h1>
<p class="sub">Learned stable dynamical-system policies, scored by dsbench.</p>
{head}</div></header>
{_nav([(sid, t) for sid, t, _, _ in sections])}
<main class="wrap">{body}</main>
<footer class="wrap">{footer}</footer>
<div id="lightbox" hidden><button class="close" aria-label="close">×</button><img alt=""><p class="cap"></p></div>
<script>{_static("report.js")}</script>
</body></html>
"""


def tables_page(df: pd.DataFrame, *, metrics=None, detail_metric: str | None = None,
                header_lines: list[str] | None = None) -> str:
    """The report's tables alone, as one self-contained page: what ``dsbench leaderboard --format
    html`` can print (no pictures, so nothing beside it)."""
    metrics = list(metrics or leaderboard.default_metrics(df))
    table, units = leaderboard.summary(df, metrics)
    metrics = [m for m in metrics if m in table.columns]
    detail = detail_metric or leaderboard.default_detail(df)
    head = "".join(f'<p class="sub">{inline_md(line)}</p>' for line in header_lines or [])
    return document("dsbench leaderboard", head, table_sections(df, table, units, metrics, detail),
                    f"Made with dsbench {esc(__version__)}; <code>dsbench report</code> adds the fields, the UR5e "
                    "paths and the jobs.")


def render_page(*, df, rows, table, units, metrics, entries, chosen, field_assets, path_assets, drawn, out: Path,
                store_root: Path, results_arg: str, command: str, folder: Path, sim: bool, fields: bool,
                notes: list[str] = ()) -> str:
    metrics = [m for m in metrics if m in table.columns]
    detail = leaderboard.default_detail(df)
    unit = units.get(detail, "")
    sections = table_sections(df, table, units, metrics, detail)
    runs_shown = any(sid == "outcomes" for sid, *_ in sections)

    if fields and field_assets:
        sections.append(("fields", "Fields", gallery(chosen, entries, field_assets, drawn, out=out, store_root=store_root,
                                                     detail=detail, unit=unit),
                         "Each learner's model on each dataset (its default parameters, first seed), from the stored "
                         "model file: streamlines of the vector field coloured by speed (darker is faster) with "
                         "direction arrows, the Lyapunov level sets of certified learners (purple), the demonstrations "
                         "(grey) and the protocol's reproductions from each demo's start (red); ★ the goal. Click a "
                         "picture for the full size; ← → step through them. <code>dsbench plot -m MODEL</code> "
                         "draws one model alone."))
    if path_assets:
        sections.append(("paths", "TCP paths", paths_gallery(chosen, entries, path_assets, drawn, out=out,
                                                             store_root=store_root),
                         "Each learner's UR5e runs (default parameters, first seed) re-simulated from its model file "
                         "with the row's starts, conditions and seed, in three projections of the goal frame (mm): "
                         "successes green, failures red with × where they ended; the first condition solid, the "
                         "second dashed; ○ the starts, ★ the goal."))
    elif not sim and runs_shown:
        sections.append(("paths", "TCP paths", "<p>Not drawn: the report was made with <code>--no-sim</code>.</p>", ""))

    records = _job_records(rows, detail, out, store_root, folder)
    jobs = ('<input class="filter" type="search" placeholder="filter jobs (learner, dataset, status…)" '
            'data-table="jobs-table" aria-label="filter jobs">' + tables.jobs_table(records, detail, unit))
    sections.append(("jobs", "Jobs", jobs,
                     "Every job, the newest row of each: its model file in the results store and its parameters "
                     "(every one, defaults included), versions and provenance as JSON."))
    failed = [r for r in records if r["status"] != "ok"]
    sections.append(("failures", f"Failures ({len(failed)})",
                     tables.failures_table(failed) if failed else "<p>No job failed.</p>",
                     "Jobs whose learner raised, passed the time-out or lost its worker twice; "
                     "<code>dsbench run --retry-failed</code> reruns them." if failed else ""))
    protocol = ('<p>Every number follows the evaluation protocol its row records '
                f'(<code>{esc(", ".join(sorted(df["protocol"].astype(str).unique())))}</code>), documented in '
                "docs/protocol.md of the dsbench repository: each scored demo is reproduced from its first sample with "
                "explicit Euler at its own time steps, the metrics are computed per demo, then pooled as mean ± std "
                "(leave one demo out, <code>lodo</code>: on the demo each fold did not fit). Units are those of the "
                "data (LASA: mm, s; UR5e: m, rad). The pictures are drawn from the stored model files with the same "
                "reproductions.</p>")
    sections.append(("protocol", "Protocol", protocol, ""))

    title = f"dsbench report: {results_arg}"
    footer = (f"Made by <code>{esc(command)}</code> with dsbench {esc(__version__)}. The page works offline: its style "
              "and script are inline, its pictures in <code>img/</code> beside it.")
    return document(title, header(df, rows, command=command, results_arg=results_arg, notes=notes), sections, footer)

"""Tables from the results store (pandas): the leaderboard is never edited by hand.

Per entry (a learner with its parameter overrides): mean ± std of each metric, pooled over every
demo of every dataset and seed for per-demo metrics, over datasets and seeds for the others;
the rank of each entry per metric (1 is best), the mean rank, and a per-dataset table.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from dsbench import registry
from dsbench.errors import DsbenchError

DEFAULT_METRICS = ("dtw", "rmse", "frechet", "sea", "vrmse", "final", "convergence", "fit_s", "infer_us", "throughput")


def entry_label(learner: str, params_json: str) -> str:
    params = json.loads(params_json) if params_json else {}
    if not params:
        return learner
    return learner + "[" + ",".join(f"{k}={v}" for k, v in sorted(params.items())) + "]"


def _pooled(rows: pd.DataFrame, metric: str, per_demo: bool) -> tuple[float, float]:
    if per_demo:
        vals = [v for s in rows["values"] for v in json.loads(s).get(metric, [])]
    else:
        vals = rows[metric].tolist() if metric in rows else []
    vals = np.asarray(vals, dtype=float)
    if vals.size == 0 or np.all(np.isnan(vals)):
        return float("nan"), float("nan")
    vals = vals[~np.isnan(vals)]
    return float(np.mean(vals)), float(np.std(vals))


def latest(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (learner, parameters, dataset, seed): the newest, so a rerun under a new plugin
    version supersedes the old row instead of being pooled with it."""
    ordered = df.sort_values("date", kind="stable")
    return ordered.drop_duplicates(["learner", "params", "dataset", "seed"], keep="last").sort_index()


def summary(df: pd.DataFrame, metrics=DEFAULT_METRICS) -> tuple[pd.DataFrame, dict]:
    """One row per entry: <metric> mean, <metric>_std, rank_<metric>, mean_rank, jobs, failed."""
    evaluators = registry.evaluators()
    df = latest(df)
    df["entry"] = [entry_label(l, p) for l, p in zip(df["learner"], df["params"])]
    ok = df[df["status"] == "ok"]
    metrics = [m for m in metrics if m in ok.columns]
    units = {}
    for s in ok["units"]:
        units.update(json.loads(s))
    out = []
    for entry, group in df.groupby("entry", sort=True):
        good = group[group["status"] == "ok"]
        rec = {"entry": entry, "jobs": len(group), "failed": int((group["status"] != "ok").sum())}
        for m in metrics:
            per_demo = evaluators.get(m).per_demo if m in evaluators else False
            rec[m], rec[f"{m}_std"] = _pooled(good, m, per_demo)
        out.append(rec)
    table = pd.DataFrame(out)
    if table.empty:
        raise DsbenchError("the results hold no rows to tabulate")
    for m in metrics:
        higher = evaluators.get(m).higher_is_better if m in evaluators else False
        table[f"rank_{m}"] = table[m].rank(ascending=not higher, method="min", na_option="bottom")
    ranked = [m for m in metrics if m not in ("fit_s", "infer_us", "throughput")]  # accuracy ranks only
    table["mean_rank"] = table[[f"rank_{m}" for m in ranked]].mean(axis=1) if ranked else np.nan
    table = table.sort_values(["mean_rank", "entry"]).reset_index(drop=True)
    # the best parameter set of each learner: its lowest mean rank (first after the sort)
    learner_of = {entry_label(l, p): l for l, p in zip(df["learner"], df["params"])}
    table["learner"] = table["entry"].map(learner_of)
    table["best"] = ~table["learner"].duplicated()
    return table, units


def per_dataset(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Rows: datasets; columns: entries; cells: (mean, std) of ``metric`` over demos and seeds."""
    evaluators = registry.evaluators()
    per_demo = evaluators.get(metric).per_demo if metric in evaluators else False
    df = latest(df)
    df["entry"] = [entry_label(l, p) for l, p in zip(df["learner"], df["params"])]
    ok = df[df["status"] == "ok"]
    cells = {}
    for (dataset, entry), group in ok.groupby(["dataset", "entry"], sort=True):
        cells.setdefault(dataset, {})[entry] = _pooled(group, metric, per_demo)
    return pd.DataFrame.from_dict(cells, orient="index").sort_index()


def fmt(value: float) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "–"
    if np.isinf(value):
        return "inf"
    a = abs(value)
    if a != 0 and (a >= 1e5 or a < 1e-3):
        return f"{value:.2e}"
    if a >= 100:
        return f"{value:.0f}"
    if a >= 10:
        return f"{value:.1f}"
    return f"{value:.2f}" if a >= 1 else f"{value:.3f}"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def render(df: pd.DataFrame, fmt_name: str = "md", metrics=DEFAULT_METRICS, detail_metric: str = "dtw",
           header_lines: list[str] | None = None) -> str:
    table, units = summary(df, metrics)
    metrics = [m for m in metrics if m in table.columns]
    if fmt_name == "csv":
        return table.to_csv(index=False)
    detail = per_dataset(df, detail_metric) if detail_metric in table.columns else pd.DataFrame()
    head = [f"{m} ({units[m]})" if units.get(m) else m for m in metrics]
    body = []
    for _, r in table.iterrows():
        cells = [f"{fmt(r[m])} ± {fmt(r[m + '_std'])} ({int(r['rank_' + m])})" for m in metrics]
        star = " ★" if r["best"] and (table["learner"] == r["learner"]).sum() > 1 else ""
        body.append([f"**{r['entry']}**{star}", fmt(r["mean_rank"]), f"{r['jobs'] - r['failed']}/{r['jobs']}", *cells])
    main_header = ["learner", "mean rank", "ok jobs", *head]
    detail_header = ["dataset", *detail.columns]
    detail_rows = [[ds, *[f"{fmt(c[0])} ± {fmt(c[1])}" if isinstance(c, tuple) else "–" for c in row]]
                   for ds, row in detail.iterrows()]
    if fmt_name == "html":
        def html(header, rows):
            th = "".join(f"<th>{h}</th>" for h in header)
            trs = "".join("<tr>" + "".join(f"<td>{c.replace('**', '')}</td>" for c in r) + "</tr>" for r in rows)
            return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"

        pre = "".join(f"<p>{line}</p>" for line in header_lines or [])
        return (f"<!doctype html><meta charset='utf-8'><title>dsbench leaderboard</title>{pre}"
                f"<h2>Summary</h2>{html(main_header, body)}"
                f"<h2>{detail_metric} per dataset</h2>{html(detail_header, detail_rows)}\n")
    if fmt_name != "md":
        raise DsbenchError(f"unknown leaderboard format {fmt_name!r} (use md, csv or html)")
    parts = ["# dsbench leaderboard", ""]
    parts += [*(header_lines or []), ""] if header_lines else []
    parts += ["Each cell: mean ± std (rank). Per-demo metrics pool every demo of every dataset and seed;",
              "`mean rank` averages the accuracy ranks (timings excluded); ★ marks each learner's best parameter set.",
              "Protocol: docs/protocol.md.", "",
              _md_table(main_header, body), "", f"## {detail_metric} per dataset (mean ± std over demos and seeds)", "",
              _md_table(detail_header, detail_rows), ""]
    return "\n".join(parts)

"""Tables from the results store (pandas): the leaderboard is never edited by hand.

Per entry (a learner with its parameter overrides): mean ± std of each metric, pooled over every
demo of every dataset and seed for per-demo metrics, over datasets and seeds for the others;
the rank of each entry per metric (1 is best), the mean rank, and a per-dataset table.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pandas as pd

from dsbench import registry
from dsbench.errors import DsbenchError

DEFAULT_METRICS = ("dtw", "rmse", "frechet", "sea", "vrmse", "final", "convergence", "fit_s", "infer_us", "throughput")
#: a store of UR5e task runs shows these by default (and task_success per dataset)
TASK_METRICS = ("task_success", "task_time", "task_pos_err", "task_rot_err", "task_path", "task_peak_speed",
                "task_peak_acc", "task_joint_viol", "task_speed_viol", "dtw", "dtw_rad", "rmse", "convergence",
                "fit_s", "infer_us")
#: the columns of the outcome table, in order (dsbench.ur5e.tasks.OUTCOMES)
OUTCOME_COLUMNS = ("success", "collision", "guard_stop", "joint_limit", "timeout", "error")


def has_task_runs(df: pd.DataFrame) -> bool:
    return "task_success" in df.columns and bool(df["task_success"].notna().any())


def default_metrics(df: pd.DataFrame) -> tuple[str, ...]:
    return TASK_METRICS if has_task_runs(df) else DEFAULT_METRICS


def default_detail(df: pd.DataFrame) -> str:
    return "task_success" if has_task_runs(df) else "dtw"


def outcomes(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (entry, dataset, condition): run counts per outcome and the failure reasons,
    from the per-run records (``runs`` column) of UR5e task rows."""
    df = latest(df)
    recs = []
    if "runs" not in df.columns:
        return pd.DataFrame()
    for _, row in df[df["status"] == "ok"].iterrows():
        runs = json.loads(row["runs"]) if isinstance(row["runs"], str) and row["runs"] else []
        entry = entry_label(row["learner"], row["params"])
        for run in runs:
            recs.append({"entry": entry, "dataset": row["dataset"], "condition": run["condition"],
                         "outcome": run["outcome"], "reason": _reason_kind(run.get("reason") or "")})
    if not recs:
        return pd.DataFrame()
    runs = pd.DataFrame(recs)
    out = []
    for (entry, dataset, condition), g in runs.groupby(["entry", "dataset", "condition"], sort=True):
        rec = {"entry": entry, "dataset": dataset, "condition": condition, "runs": len(g)}
        rec.update({c: int((g["outcome"] == c).sum()) for c in OUTCOME_COLUMNS})
        failed = g[g["outcome"] != "success"]
        counts = failed.groupby(["outcome", "reason"]).size().sort_values(ascending=False, kind="stable")
        rec["reasons"] = "; ".join(f"{o}: {r} ×{n}" for (o, r), n in counts.items())
        out.append(rec)
    return pd.DataFrame(out)


def _reason_kind(reason: str) -> str:
    """A reason without its run-specific figures ("heading into a singularity: manipulability 0.05
    falling to ..." is "heading into a singularity"), so that runs failing alike are counted together."""
    parts = reason.split(": ")
    kept = [p for p in itertools.takewhile(lambda p: not any(c.isdigit() for c in p), parts)]
    return ": ".join(kept) or reason


def _outcome_markdown(table: pd.DataFrame) -> list[str]:
    header = ["learner", "dataset", "condition", "runs", *[c.replace("_", " ") for c in OUTCOME_COLUMNS], "why runs failed"]
    rows = [[f"**{r['entry']}**", r["dataset"], r["condition"], str(r["runs"]),
             *[str(r[c]) for c in OUTCOME_COLUMNS], r["reasons"] or "–"] for _, r in table.iterrows()]
    return ["## Outcomes of the task runs (count per learner, dataset and condition)", "",
            "Every run ends in one outcome: success, collision (contact: the controller's protective stop), "
            "guard stop (the kinematic guard: singularity or joint end ahead), joint limit, time-out, or error.", "",
            _md_table(header, rows), ""]


def evaluator_of(metric: str):
    """The evaluator behind a metric column (``dtw_rad`` is ``dtw`` on a further unit group), or None."""
    evaluators = registry.evaluators()
    for name in (metric, metric.rsplit("_", 1)[0]):
        if name in evaluators:
            return evaluators.get(name)
    return None


def is_reference(learner: str) -> bool:
    """A reference policy (``oracle = True``, e.g. the UR5e oracle that knows the scene): listed to
    prove the tasks solvable, never ranked against the learners."""
    try:
        return bool(getattr(registry.learners().get(learner), "oracle", False))
    except Exception:  # not installed here: an ordinary entry
        return False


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
    version supersedes the old row instead of being pooled with it. Datasets get their short names."""
    from dsbench.runner import short_dataset_name

    ordered = df.sort_values("date", kind="stable")
    out = ordered.drop_duplicates(["learner", "params", "dataset", "seed"], keep="last").sort_index().copy()
    out["dataset"] = out["dataset"].map(short_dataset_name)
    return out


def coverage_note(df: pd.DataFrame) -> str | None:
    """A sentence when the entries were scored on different datasets × seeds (their means then
    pool different jobs), else None."""
    df = latest(df)
    df = df[df["status"] == "ok"]
    cover = {entry_label(l, p): frozenset(zip(g["dataset"], g["seed"]))
             for (l, p), g in df.groupby(["learner", "params"], sort=True)}
    if len(set(cover.values())) <= 1:
        return None
    parts = []
    for entry, pairs in cover.items():
        n_data, n_seeds = len({d for d, _ in pairs}), len({s for _, s in pairs})
        parts.append(f"{entry} {len(pairs)} jobs ({n_data} datasets, {n_seeds} seeds)")
    return ("Entries were scored on different datasets × seeds, so their means pool different jobs: "
            + "; ".join(parts) + ".")


def summary(df: pd.DataFrame, metrics=DEFAULT_METRICS) -> tuple[pd.DataFrame, dict]:
    """One row per entry: <metric> mean, <metric>_std, rank_<metric>, mean_rank, jobs, failed."""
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
        rec = {"entry": entry, "jobs": len(group), "failed": int((group["status"] != "ok").sum()),
               "seeds": int(good["seed"].nunique())}
        for m in metrics:
            per_demo = getattr(evaluator_of(m), "per_demo", False)
            rec[m], rec[f"{m}_std"] = _pooled(good, m, per_demo)
        out.append(rec)
    table = pd.DataFrame(out)
    if table.empty:
        raise DsbenchError("the results hold no rows to tabulate")
    learner_of = {entry_label(l, p): l for l, p in zip(df["learner"], df["params"])}
    table["reference"] = table["entry"].map(lambda e: is_reference(learner_of[e]))
    # references (the oracle) are ranked among themselves only: the learners' ranks ignore them
    ranked_rows = ~table["reference"]
    for m in metrics:
        higher = getattr(evaluator_of(m), "higher_is_better", False)
        table[f"rank_{m}"] = table[m].where(ranked_rows).rank(ascending=not higher, method="min", na_option="bottom")
        table.loc[table["jobs"] == table["failed"], f"rank_{m}"] = np.nan  # nothing to rank: no ok job
        table.loc[table["reference"], f"rank_{m}"] = np.nan
    ranked = [m for m in metrics if m not in ("fit_s", "infer_us", "throughput")]  # accuracy ranks only
    table["mean_rank"] = table[[f"rank_{m}" for m in ranked]].mean(axis=1) if ranked else np.nan
    table = table.sort_values(["mean_rank", "entry"], na_position="last").reset_index(drop=True)
    # the best parameter set of each learner: its lowest mean rank (first after the sort)
    table["learner"] = table["entry"].map(learner_of)
    table["best"] = ~table["learner"].duplicated()
    return table, units


def per_dataset(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Rows: datasets; columns: entries; cells: (mean, std) of ``metric`` over demos and seeds."""
    per_demo = getattr(evaluator_of(metric), "per_demo", False)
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
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]  # a cell's | is escaped
    return "\n".join(lines)


def _rank(value) -> str:
    return "–" if value is None or np.isnan(value) else str(int(value))


def render(df: pd.DataFrame, fmt_name: str = "md", metrics=None, detail_metric: str | None = None,
           header_lines: list[str] | None = None) -> str:
    """The leaderboard as md, csv or html; metrics and the per-dataset metric default to what
    the store holds (the task metrics for UR5e task runs, protocol metrics otherwise)."""
    metrics = metrics or default_metrics(df)
    detail_metric = detail_metric or default_detail(df)
    table, units = summary(df, metrics)
    metrics = [m for m in metrics if m in table.columns]
    if fmt_name == "csv":
        return table.to_csv(index=False)
    detail = per_dataset(df, detail_metric) if detail_metric in table.columns else pd.DataFrame()
    head = [f"{m} ({units[m]})" if units.get(m) else m for m in metrics]
    body = []
    for _, r in table.iterrows():
        cells = [f"{fmt(r[m])} ± {fmt(r[m + '_std'])} ({_rank(r['rank_' + m])})" for m in metrics]
        star = " ★" if r["best"] and (table["learner"] == r["learner"]).sum() > 1 else ""
        ref = " (reference, not ranked)" if r["reference"] else ""
        body.append([f"**{r['entry']}**{star}{ref}", fmt(r["mean_rank"]), f"{r['jobs'] - r['failed']}/{r['jobs']}",
                     str(r["seeds"]), *cells])
    main_header = ["learner", "mean rank", "ok jobs", "seeds", *head]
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
    note = coverage_note(df)
    parts += [f"**Note:** {note}", ""] if note else []
    parts += ["Each cell: mean ± std (rank). Per-demo metrics pool every demo of every dataset and seed;",
              "`mean rank` averages the accuracy ranks (timings excluded); ★ marks each learner's best parameter set.",
              "Protocol: docs/protocol.md.", "",
              _md_table(main_header, body), "", f"## {detail_metric} per dataset (mean ± std over demos and seeds)", "",
              _md_table(detail_header, detail_rows), ""]
    runs = outcomes(df)
    if not runs.empty:
        parts += _outcome_markdown(runs)
    return "\n".join(parts)

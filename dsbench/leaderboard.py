"""Tables from the results store (pandas): the leaderboard is never edited by hand.

Per entry (a learner with its parameter overrides): mean ± std of each metric, pooled over every
demo of every dataset and seed for per-demo metrics, over datasets and seeds for the others;
with at least ``stats.MIN_DATASETS`` datasets also a 95% bootstrap interval over datasets, ties
where intervals overlap and a paired test of the top two (:mod:`dsbench.stats`); the rank of each
entry per metric (1 is best), the mean rank, and a per-dataset table.
"""

from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pandas as pd

from dsbench import registry, stats
from dsbench.errors import DsbenchError

DEFAULT_METRICS = ("dtw", "rmse", "frechet", "sea", "vrmse", "final", "convergence", "fit_s", "infer_us", "throughput")
#: a store of UR5e task runs shows these by default (and task_success per dataset)
TASK_METRICS = ("task_success", "task_time", "task_pos_err", "task_rot_err", "task_path", "task_peak_speed",
                "task_peak_acc", "task_joint_viol", "task_speed_viol", "dtw", "dtw_rad", "rmse", "convergence",
                "fit_s", "infer_us")
#: the columns of the outcome table, in order (dsbench.ur5e.tasks.OUTCOMES)
OUTCOME_COLUMNS = ("success", "collision", "guard_stop", "joint_limit", "timeout", "error")
#: a number in a failure reason: a digit that does not continue a name (wrist_3_link holds none)
_NUMBER = re.compile(r"(?<![A-Za-z_])\d")
#: why a row would not be served to a run here (:func:`staleness`); "" means it would
STALE_REASONS = {"code": "code that has since changed", "versions": "plugin versions since changed",
                 "data": "data that has since changed"}
UNCHECKED = "unchecked"
#: what the header says about a registered split (docs/protocol.md, *Splits*)
SPLITS = {
    "lasa/heldout": "the held-out shapes, on which no default and no model selection was chosen",
    "lasa/tune": "the tuning shapes, on which every learner's defaults were chosen (they flatter every learner)",
    "lasa/all": "tuning and held-out shapes together (`lasa/heldout` is the fair comparison)",
}


def protocol_family(version) -> str:
    """``lodo`` for leave-one-demo-out rows (lodo-v1, ...), else ``v2`` (v1 and v2 rows: every demo scored)."""
    return "lodo" if isinstance(version, str) and version.startswith("lodo") else "v2"


def families(df: pd.DataFrame) -> list[str]:
    """The protocol families of a store's rows (a frame without a protocol column is v2)."""
    if "protocol" not in df.columns:
        return ["v2"]
    return sorted({protocol_family(v) for v in df["protocol"]})


def check_one_protocol(df: pd.DataFrame) -> str:
    """The store's one protocol family; rows of v2 and of lodo measure different things and never share a table."""
    found = families(df)
    if len(found) > 1:
        raise DsbenchError("the results hold rows of protocols v2 and lodo, which measure different things; "
                           "pick one with `dsbench leaderboard --protocol v2` (or lodo), or keep them in separate stores")
    return found[0]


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
    falling to ..." is "heading into a singularity"), so that runs failing alike are counted together: it
    ends before the first part that holds a number (a digit inside a name, wrist_3_link, is no number)."""
    parts = reason.split(": ")
    kept = [p for p in itertools.takewhile(lambda p: not _NUMBER.search(p), parts)]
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


def staleness(df: pd.DataFrame) -> pd.Series:
    """Per row, why a ``dsbench run`` here would not serve it from the cache: ``"code"`` (the learner's, dsbench's
    or an evaluator's source differs from what made it), ``"versions"``, ``"data"`` (the dataset's files changed),
    or ``""`` when it would. ``"unchecked"`` where this checkout cannot tell: the learner is not installed, the
    dataset cannot be loaded, or the row records no code or data hash."""
    from dsbench import registry
    from dsbench.provenance import demos_fingerprint
    from dsbench.runner import learner_code, learner_versions, load_dataset

    installed = registry.learners()
    learners: dict[str, tuple[dict, dict] | None] = {}
    datasets: dict[str, str | None] = {}

    def now_code(name):
        if name not in learners:
            learners[name] = (learner_code(name), learner_versions(name)) if name in installed else None
        return learners[name]

    def now_data(name):
        if name not in datasets:
            try:
                datasets[name] = demos_fingerprint(load_dataset(name))
            except Exception:  # a path since removed, a dataset no longer registered
                datasets[name] = None
        return datasets[name]

    def column(name):
        return df[name] if name in df.columns else pd.Series([""] * len(df), index=df.index)

    reasons = []
    for learner, code, versions, dataset, data in zip(df["learner"], column("code"), column("versions"),
                                                      df["dataset"], column("data_hash")):
        code = json.loads(code) if isinstance(code, str) and code else {}
        current = now_code(str(learner))
        if current is None or not code:
            reasons.append(UNCHECKED)
        elif code != current[0]:
            reasons.append("code")
        elif json.loads(versions or "{}") != current[1]:
            reasons.append("versions")
        else:
            now = now_data(str(dataset)) if data else None
            reasons.append(UNCHECKED if now is None else "data" if data != now else "")
    return pd.Series(reasons, index=df.index, dtype=object)


def numerics_of(rows: pd.DataFrame) -> pd.Series:
    """Per row, the numerics it ran with: "native" for rows written before the column existed."""
    if "numerics" not in rows.columns:
        return pd.Series("native", index=rows.index, dtype=object)
    return rows["numerics"].fillna("native")


def is_stale(why: pd.Series) -> pd.Series:
    """Per row of ``staleness``'s answer, whether the row is stale (a run here would make it again): unchecked
    rows are not."""
    return why.isin(list(STALE_REASONS))


def load_rows(results, datasets=None, protocol=None, numerics=None) -> tuple[pd.DataFrame, list[str]]:
    """The rows a table is made from: the store's, narrowed to ``datasets``, the ``protocol`` family and the
    ``numerics`` (dsbench/numerics.py: "native" or "portable"; None: both, the newest row of a job winning), less
    the rows a run here would not serve from the cache (code, plugin versions or data changed since), so a
    table never mixes in results of code that has since changed. Returns them and the sentences that say what
    was left out or could not be checked, for the table's header."""
    from dsbench.results import ResultsStore
    from dsbench.runner import expand_datasets

    df = ResultsStore(results).load()
    if datasets:
        wanted = set(expand_datasets(datasets))
        df = df[df["dataset"].isin(wanted)]
        if df.empty:
            raise DsbenchError(f"no results for {', '.join(datasets)} in {results}")
    if protocol:
        df = df[df["protocol"].map(protocol_family) == protocol]
        if df.empty:
            raise DsbenchError(f"no rows of protocol {protocol} in {results}")
    if numerics:
        df = df[numerics_of(df) == numerics]
        if df.empty:
            raise DsbenchError(f"no rows of {numerics} numerics in {results}"
                               + (f" for {', '.join(datasets)}" if datasets else "")
                               + f"; `dsbench run --numerics {numerics}` makes them")
    why = staleness(df)
    stale = is_stale(why)
    notes = []
    if stale.any():
        parts = [f"{n} of {STALE_REASONS[r]} ({_by_learner(df[why == r])})" for r, n in why[stale].value_counts().items()]
        notes.append(f"Left out {_rows(int(stale.sum()), 'stale row')} of {results}: " + "; ".join(parts)
                     + ". `dsbench run` with the same arguments makes them again.")
    if (why == UNCHECKED).any():
        notes.append(f"{_rows(int((why == UNCHECKED).sum()), 'row')} could not be checked against the code here "
                     f"({_by_learner(df[why == UNCHECKED])}: learner not installed, dataset not loadable, or no "
                     "code or data hash recorded); they are shown.")
    if stale.all():
        raise DsbenchError(f"every row in {results} was made by code, plugin versions or data that have since "
                           f"changed ({_by_learner(df)}); run `dsbench run` again to make them with the code here")
    return df[~stale], notes


def _rows(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _by_learner(rows: pd.DataFrame) -> str:
    return ", ".join(f"{learner} {n}" for learner, n in rows["learner"].value_counts().sort_index().items())


def latest(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (learner, parameters, dataset, seed, fold): the newest, so a rerun under a new plugin
    version supersedes the old row instead of being pooled with it. Datasets get their short names;
    ``fold`` is -1 for rows that score every demo (protocol v2, and rows written before folds existed).

    The rows come back in the order of that identity, not of the store's file names (the cache keys): a mean
    pools its values in row order, and floating-point sums depend on the order, so the same results under new
    keys (a rerun after a code change that moved no metric) make the same table to the last bit."""
    from dsbench.runner import short_dataset_name

    identity = ["learner", "params", "dataset", "seed", "fold"]
    df = df.copy()
    df["fold"] = df["fold"].fillna(-1).astype(int) if "fold" in df.columns else -1
    ordered = df.sort_values("date", kind="stable")
    out = ordered.drop_duplicates(identity, keep="last").sort_values(identity, kind="stable").copy()
    out["dataset"] = out["dataset"].map(short_dataset_name)
    return out


def coverage_note(df: pd.DataFrame) -> str | None:
    """A sentence when the entries were scored on different datasets × seeds (their means then
    pool different jobs), else None."""
    df = latest(df)
    df = df[df["status"] == "ok"]
    cover = {entry_label(l, p): frozenset(zip(g["dataset"], g["seed"], g["fold"]))
             for (l, p), g in df.groupby(["learner", "params"], sort=True)}
    if len(set(cover.values())) <= 1:
        return None
    parts = []
    for entry, pairs in cover.items():
        n_data, n_seeds = len({d for d, _, _ in pairs}), len({s for _, s, _ in pairs})
        parts.append(f"{entry} {len(pairs)} jobs ({n_data} datasets, {n_seeds} seeds)")
    return ("Entries were scored on different datasets × seeds, so their means pool different jobs: "
            + "; ".join(parts) + ".")


def dataset_values(rows: pd.DataFrame, metric: str, per_demo: bool) -> pd.Series:
    """One value per dataset: the metric's mean over the dataset's demos, seeds (and lodo folds) in ``rows``;
    the unit the bootstrap resamples and the paired test pairs."""
    return pd.Series({ds: _pooled(g, metric, per_demo)[0] for ds, g in rows.groupby("dataset", sort=True)},
                     dtype=float)


def _entries(df: pd.DataFrame) -> pd.DataFrame:
    df = latest(df)
    df["entry"] = [entry_label(l, p) for l, p in zip(df["learner"], df["params"])]
    return df


def summary(df: pd.DataFrame, metrics=DEFAULT_METRICS) -> tuple[pd.DataFrame, dict]:
    """One row per entry: <metric> mean, <metric>_std, <metric>_lo and _hi (the 95% bootstrap interval
    over datasets, NaN when ``intervals`` is off), rank_<metric>, tie_<metric>, mean_rank, jobs, failed,
    seeds, datasets, reference, partial, learner, best. ``table.attrs["intervals"]``: whether every ranked
    entry has ``stats.MIN_DATASETS`` datasets, so that intervals and ties are shown. ``partial`` marks the
    entries with fewer datasets than that while others have enough: listed, not ranked."""
    check_one_protocol(df)
    df = _entries(df)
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
            rec[f"{m}_lo"], rec[f"{m}_hi"] = stats.bootstrap_ci(dataset_values(good, m, per_demo))
        rec["datasets"] = int(good["dataset"].nunique())
        out.append(rec)
    table = pd.DataFrame(out)
    if table.empty:
        raise DsbenchError("the results hold no rows to tabulate")
    learner_of = {entry_label(l, p): l for l, p in zip(df["learner"], df["params"])}
    table["reference"] = table["entry"].map(lambda e: is_reference(learner_of[e]))
    # references (the oracle) are ranked among themselves only: the learners' ranks ignore them
    ranked_rows = ~table["reference"] & (table["jobs"] > table["failed"])
    # an entry on fewer datasets than a bootstrap needs (a figure's one-shape ablation in the same store) is
    # listed, not ranked, beside entries that have enough: else it would switch the intervals off for all
    enough = table["datasets"] >= stats.MIN_DATASETS
    table["partial"] = ranked_rows & ~enough & bool((ranked_rows & enough).any())
    ranked_rows &= ~table["partial"]
    intervals = bool(ranked_rows.any()) and int(table.loc[ranked_rows, "datasets"].min()) >= stats.MIN_DATASETS
    for m in metrics:
        higher = getattr(evaluator_of(m), "higher_is_better", False)
        if intervals:  # ranks whose intervals overlap are ties (stats.tie_ranks)
            table[f"rank_{m}"], table[f"tie_{m}"] = stats.tie_ranks(
                table[m].where(ranked_rows), table[f"{m}_lo"], table[f"{m}_hi"], higher_is_better=higher)
        else:
            table[[f"{m}_lo", f"{m}_hi"]] = np.nan
            table[f"rank_{m}"] = table[m].where(ranked_rows).rank(ascending=not higher, method="min", na_option="bottom")
            table[f"tie_{m}"] = False
        table.loc[~ranked_rows, f"rank_{m}"] = np.nan  # a reference, or nothing to rank: no ok job
    ranked = [m for m in metrics if m not in ("fit_s", "infer_us", "throughput")]  # accuracy ranks only
    table["mean_rank"] = table[[f"rank_{m}" for m in ranked]].mean(axis=1) if ranked else np.nan
    table = table.sort_values(["mean_rank", "entry"], na_position="last").reset_index(drop=True)
    # the best parameter set of each learner: its lowest mean rank (first after the sort)
    table["learner"] = table["entry"].map(learner_of)
    table["best"] = ~table["learner"].duplicated()
    table.attrs["intervals"] = intervals
    return table, units


def paired_top_two(df: pd.DataFrame, table: pd.DataFrame, metric: str) -> dict | None:
    """The Wilcoxon signed-rank test (:func:`dsbench.stats.paired_test`) of the table's first two ranked
    entries on ``metric``, paired by dataset (each dataset's mean over demos and seeds), or None when the
    table has no intervals or fewer than two ranked entries."""
    ranked = table[table["mean_rank"].notna()]
    if not table.attrs.get("intervals") or len(ranked) < 2 or metric not in table.columns:
        return None
    a, b = ranked["entry"].iloc[0], ranked["entry"].iloc[1]
    ok = _entries(df)
    ok = ok[ok["status"] == "ok"]
    per_demo = getattr(evaluator_of(metric), "per_demo", False)
    va = dataset_values(ok[ok["entry"] == a], metric, per_demo)
    vb = dataset_values(ok[ok["entry"] == b], metric, per_demo)
    common = va.index.intersection(vb.index)
    result = stats.paired_test(va[common].to_numpy(), vb[common].to_numpy())
    higher = getattr(evaluator_of(metric), "higher_is_better", False)
    return {**result, "a": a, "b": b, "metric": metric, "higher_is_better": higher}


def paired_line(test: dict) -> str:
    better = "higher" if test["higher_is_better"] else "lower"
    a_better = test["a_higher"] if test["higher_is_better"] else test["a_lower"]
    return (f"**Paired test of the top two** ({test['metric']}, one value per dataset: its mean over demos and seeds): "
            f"{test['a']} vs {test['b']} on {test['n']} datasets, Wilcoxon signed-rank p = {fmt(test['p'])} "
            f"(two-sided); {test['a']} is {better} on {a_better} of {test['n']}.")


def per_dataset(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Rows: datasets; columns: entries; cells: (mean, std) of ``metric`` over demos and seeds."""
    per_demo = getattr(evaluator_of(metric), "per_demo", False)
    df = _entries(df)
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


def _rank(value, tied: bool = False) -> str:
    return "–" if value is None or np.isnan(value) else ("=" if tied else "") + str(int(value))


def registered_split(datasets) -> str | None:
    """The registered group (``lasa/heldout``) whose members are exactly ``datasets``, else None."""
    wanted = set(datasets)
    regs = registry.datasets()
    names = [n for n in SPLITS if n in regs.names()] + regs.names()  # lasa/tune before its alias lasa/six
    for name in names:
        target = regs.entry(name).target
        if isinstance(target, (list, tuple)) and set(target) == wanted:
            return name
    return None


def context_lines(df: pd.DataFrame, table: pd.DataFrame) -> list[str]:
    """What a reader needs before the numbers: the protocol when it is lodo, the split, the seeds and how
    the intervals and ties are made (or why there are none)."""
    rows = latest(df)
    ok = rows[rows["status"] == "ok"]
    lines = []
    if families(df) == ["lodo"]:
        lines.append("**Protocol: leave one demo out** (lodo-v1): each dataset is fitted once per demo, on all its "
                     "other demos, and scored on the demo it did not see, reproduced from that demo's start; per-demo "
                     "metrics pool the held-out demos, `ok jobs` counts folds (docs/protocol.md, *Leave one demo out*).")
    datasets = sorted(rows["dataset"].unique())
    split = registered_split(datasets)
    if split is not None:
        lines.append(f"**Split:** `{split}`, {len(datasets)} datasets" + (f": {SPLITS[split]}." if split in SPLITS else "."))
    else:
        lines.append(f"**Split:** {n_datasets(len(datasets))}, not a registered split.")
    lines.append(_seeds_line(ok))
    if table.attrs.get("intervals"):
        lines.append(f"**Intervals:** [low, high] is the {stats.CONFIDENCE:.0%} percentile bootstrap interval of the mean "
                     f"over datasets: datasets (shapes) resampled with replacement, never demos, each one's value its "
                     f"mean over demos and seeds; {stats.N_RESAMPLES:,} resamples, fixed seed. **Ties:** down the table "
                     "by mean, an entry whose interval overlaps that of the best entry of its group shares that rank, "
                     "marked `=`; the first that does not opens the next group.")
        partial = table.loc[table["partial"], "entry"].tolist()
        if partial:
            lines.append(f"**Not ranked:** {', '.join(partial)}: fewer than {stats.MIN_DATASETS} datasets each (an "
                         "ablation of a few shapes, such as those `dsbench figures` adds to the store), too few for "
                         "an interval; listed with mean ± std, left out of the ranks, ties and paired test.")
    else:
        ranked = ~table["reference"] & (table["jobs"] > table["failed"])  # no partial entries without intervals
        n = int(table.loc[ranked, "datasets"].min()) if ranked.any() else 0
        lines.append(f"**Intervals:** none: an entry has {n_datasets(n)}, and a bootstrap over datasets "
                     f"needs at least {stats.MIN_DATASETS} (over one it means nothing); cells are mean ± std over "
                     "demos and seeds, and only equal values tie.")
    return lines


def n_datasets(n: int) -> str:
    """ "1 dataset", "6 datasets": the count every table line and badge writes."""
    return f"{int(n)} dataset{'s' * (int(n) != 1)}"


def _seeds_line(ok: pd.DataFrame) -> str:
    """The seeds each dataset was scored with: one set when all share it, else each set and its datasets."""
    per_dataset = ok.groupby("dataset")["seed"].agg(lambda s: tuple(sorted(int(x) for x in s.unique())))
    if per_dataset.nunique() <= 1:
        seeds = per_dataset.iloc[0] if len(per_dataset) else ()
        return f"**Seeds:** {len(seeds)} ({', '.join(map(str, seeds))}) per dataset."
    groups = sorted(per_dataset.groupby(per_dataset).groups.items(), key=lambda kv: (-len(kv[0]), kv[0]))
    parts = [f"{len(seeds)} ({', '.join(map(str, seeds))}) on {n_datasets(len(names))}"
             + (f" ({', '.join(sorted(names))})" if len(names) <= 6 else "") for seeds, names in groups]
    return ("**Seeds:** not the same on every dataset: " + "; ".join(parts)
            + ". Each dataset counts once in the intervals, whatever its number of seeds.")


def render(df: pd.DataFrame, fmt_name: str = "md", metrics=None, detail_metric: str | None = None,
           header_lines: list[str] | None = None) -> str:
    """The leaderboard as md or csv; metrics and the per-dataset metric default to what
    the store holds (the task metrics for UR5e task runs, protocol metrics otherwise)."""
    metrics = metrics or default_metrics(df)
    detail_metric = detail_metric or default_detail(df)
    table, units = summary(df, metrics)
    metrics = [m for m in metrics if m in table.columns]
    if fmt_name == "csv":
        return table.to_csv(index=False)
    intervals = table.attrs["intervals"]
    detail = per_dataset(df, detail_metric) if detail_metric in table.columns else pd.DataFrame()
    test = paired_top_two(df, table, detail_metric)
    context = context_lines(df, table)
    head = [f"{m} ({units[m]})" if units.get(m) else m for m in metrics]

    def cell(r, m):
        rank = _rank(r["rank_" + m], r["tie_" + m])
        if intervals and not np.isnan(r[m + "_lo"]):
            return f"{fmt(r[m])} [{fmt(r[m + '_lo'])}, {fmt(r[m + '_hi'])}] ({rank})"
        return f"{fmt(r[m])} ± {fmt(r[m + '_std'])} ({rank})"

    body = []
    for _, r in table.iterrows():
        cells = [cell(r, m) for m in metrics]
        star = " ★" if r["best"] and (table["learner"] == r["learner"]).sum() > 1 else ""
        ref = (" (reference, not ranked)" if r["reference"]
               else f" ({n_datasets(r['datasets'])}, not ranked)" if r["partial"] else "")
        body.append([f"**{r['entry']}**{star}{ref}", fmt(r["mean_rank"]), f"{r['jobs'] - r['failed']}/{r['jobs']}",
                     str(r["seeds"]), *cells])
    main_header = ["learner", "mean rank", "ok jobs", "seeds", *head]
    detail_header = ["dataset", *detail.columns]
    detail_rows = [[ds, *[f"{fmt(c[0])} ± {fmt(c[1])}" if isinstance(c, tuple) else "–" for c in row]]
                   for ds, row in detail.iterrows()]
    if fmt_name != "md":
        # html is the report's tables page (dsbench.report.page.tables_page; cli imports it: no import cycle)
        raise DsbenchError(f"unknown leaderboard format {fmt_name!r} (use md or csv)")
    parts = ["# dsbench leaderboard", ""]
    parts += [*(header_lines or []), ""] if header_lines else []
    parts += [line for c in context for line in (c, "")]
    note = coverage_note(df)
    parts += [f"**Note:** {note}", ""] if note else []
    cell_text = "mean [95% interval] (rank; =k a tie)" if intervals else "mean ± std (rank)"
    parts += [f"Each cell: {cell_text}. Per-demo metrics pool every demo of every dataset and seed;",
              "`mean rank` averages the accuracy ranks (timings excluded); ★ marks each learner's best parameter set.",
              "Protocol: docs/protocol.md.", "",
              _md_table(main_header, body), ""]
    parts += [paired_line(test), ""] if test else []
    parts += [f"## {detail_metric} per dataset (mean ± std over demos and seeds)", "",
              _md_table(detail_header, detail_rows), ""]
    runs = outcomes(df)
    if not runs.empty:
        parts += _outcome_markdown(runs)
    return "\n".join(parts)

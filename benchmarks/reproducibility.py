"""Do this machine's rows agree with other machines' to the bit? One job per learner, under both numerics.

    python benchmarks/reproducibility.py               # native and portable, appended to reproducibility.jsonl
    python benchmarks/reproducibility.py --no-record
    python benchmarks/reproducibility.py --modes portable -d lasa/six -s 0 1 2   # 90 jobs: a wider check
    python benchmarks/reproducibility.py --modes portable -d lasa/heldout -s 0 1 2 --results results/portable
                                                     # the store kept, for `dsbench leaderboard --results ...`

Each mode runs `dsbench run` on lasa/GShape seed 0 (or the datasets and seeds named) for every learner (a fresh
store in a temporary folder, two workers), and each job's fingerprint is a hash of its accuracy metrics' per-demo
values (DTW, RMSE, Fréchet, SEA, velocity RMSE, final distance, convergence: every number a fit's bits decide,
timings left out). Every mode's record per dataset and seed (machine, revision, the code hashes of the rows' keys,
fingerprints) is appended as one line to benchmarks/reproducibility.jsonl, and compared with the records of other
machines of the same dataset, seed and code: under ``portable`` (dsbench/numerics.py) every fingerprint should
agree on every x86-64 CPU with AVX2 and FMA, under ``native`` the fits may differ on a CPU of other vector width
(an AVX-512 one against an AVX2 one). With more than one dataset or seed it prints a count per learner.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

LEARNERS = ("linear", "il2s", "clf_gmr", "neum_gpr", "seds")
DATASETS, SEEDS = ["lasa/GShape"], [0]
ACCURACY = ("dtw", "rmse", "frechet", "sea", "vrmse", "final", "convergence")
RECORD = Path(__file__).with_name("reproducibility.jsonl")


def fingerprint(values: dict) -> str:
    """A hash of a row's accuracy metrics, every per-demo value to the last bit (their float64 repr)."""
    picked = {k: [repr(float(v)) for v in values[k]] for k in ACCURACY if k in values}
    return hashlib.sha256(json.dumps(picked, sort_keys=True).encode()).hexdigest()[:16]


def run_mode(mode: str, datasets=DATASETS, seeds=SEEDS, keep: str | None = None) -> list[dict]:
    """Run the jobs under ``mode`` in a fresh store (or in ``keep``, kept for a leaderboard); the record of what
    they gave, one per dataset and seed."""
    import contextlib

    import pandas as pd

    from dsbench import provenance
    from dsbench.leaderboard import numerics_of
    from dsbench.results import ResultsStore

    with (contextlib.nullcontext(keep) if keep else tempfile.TemporaryDirectory()) as tmp:
        cmd = [sys.executable, "-m", "dsbench.cli", "run", *(w for n in LEARNERS for w in ("-l", n)),
               *(w for d in datasets for w in ("-d", d)), *(w for s in seeds for w in ("-s", str(s))),
               "--results", tmp, "-j", "2", "-q", "--numerics", mode]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"reproducibility.py: {' '.join(cmd[2:])} failed:\n{done.stderr}{done.stdout}")
        rows: pd.DataFrame = ResultsStore(tmp).load()
    # a kept store may hold other rows too: the record is of this run's jobs
    rows = rows[(numerics_of(rows) == mode) & rows["dataset"].isin(_names(datasets)) & rows["seed"].isin(seeds)]
    records, date = [], provenance.now()
    for (dataset, seed), group in rows.sort_values(["dataset", "seed", "learner"]).groupby(["dataset", "seed"], sort=False):
        jobs = {row["learner"]: {"fingerprint": fingerprint(json.loads(row["values"])), "dtw": float(row["dtw"]),
                                 "code": json.loads(row["code"])} for _, row in group.iterrows()}
        records.append({"mode": mode, "machine": group["machine"].iloc[0], "git": group["git"].iloc[0], "date": date,
                        "dataset": dataset, "seed": int(seed), "jobs": jobs})
    return records


def _names(datasets) -> set[str]:
    """The datasets that names and splits (lasa/six, lasa/heldout) stand for."""
    from dsbench.runner import expand_datasets

    return set(expand_datasets(list(datasets)))


def verdicts(record: dict, earlier: list[dict]) -> dict[str, tuple[set, set, set]]:
    """Per job: the other machines whose record of the same mode, dataset, seed and code agrees and those whose
    differs, and, with neither, those whose record at other code gave the same bits."""
    out = {}
    for learner, job in record["jobs"].items():
        same, other, elsewhere = set(), set(), set()
        for old in earlier:
            was = old["jobs"].get(learner)
            if (old["mode"] != record["mode"] or old["machine"] == record["machine"] or not was
                    or (old.get("dataset"), old.get("seed")) != (record["dataset"], record["seed"])):
                continue
            if was["code"] != job["code"]:
                if was["fingerprint"] == job["fingerprint"]:
                    elsewhere.add(f"{old['machine']} at {old.get('git', '?')}")
                continue
            (same if was["fingerprint"] == job["fingerprint"] else other).add(old["machine"])
        out[learner] = (same, other, set() if same or other else elsewhere)
    return out


def compare(record: dict, earlier: list[dict]) -> list[str]:
    """One line per job: what the other machines' records say (``verdicts``)."""
    lines = []
    for learner, (same, other, elsewhere) in verdicts(record, earlier).items():
        verdict = ("; ".join([*(f"same as {m}" for m in sorted(same)), *(f"DIFFERS from {m}" for m in sorted(other))])
                   if same or other else "no other machine's record at this code" +
                   "".join(f"; the same bits as {m} (other code)" for m in sorted(elsewhere)))
        job = record["jobs"][learner]
        lines.append(f"  {record['mode']:<9} {learner:<9} dtw {job['dtw']:10.6g}  {job['fingerprint']}  {verdict}")
    return lines


def tally(records: list[dict], earlier: list[dict]) -> list[str]:
    """One line per learner over many records: how many of its jobs agree with, differ from or have no record
    of another machine (at this code; at other code in brackets)."""
    counts: dict[str, list[int]] = {}
    for record in records:
        for learner, (same, other, elsewhere) in verdicts(record, earlier).items():
            c = counts.setdefault(learner, [0, 0, 0, 0, 0])
            c[0] += 1
            c[1 if other else 2 if same else 3] += 1
            c[4] += bool(elsewhere)
    return [f"  {records[0]['mode']:<9} {learner:<9} {n} jobs: {differ} DIFFER, {same} the same as another machine's, "
            f"{alone} without another machine's record at this code ({moved} of them the same bits at other code)"
            for learner, (n, differ, same, alone, moved) in sorted(counts.items())]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", nargs="+", default=["native", "portable"], choices=["native", "portable"])
    ap.add_argument("-d", "--datasets", nargs="+", default=DATASETS, help="datasets or splits (default lasa/GShape)")
    ap.add_argument("-s", "--seeds", nargs="+", type=int, default=SEEDS, help="seeds (default 0)")
    ap.add_argument("--no-record", action="store_true", help="print only; append nothing to reproducibility.jsonl")
    ap.add_argument("--results", help="run in this store and keep it (with one mode: a leaderboard of its rows)")
    args = ap.parse_args(argv)
    earlier = [json.loads(line) for line in RECORD.read_text().splitlines() if line.strip()] if RECORD.exists() else []
    os.environ.pop("DSBENCH_NUMERICS", None)  # each mode is named on its run's command line
    for mode in args.modes:
        records = run_mode(mode, args.datasets, args.seeds, args.results)
        head = records[0]
        where = (f"{head['dataset']} seed {head['seed']}" if len(records) == 1 else
                 f"{len(records)} datasets x seeds ({' '.join(args.datasets)}; seeds {' '.join(map(str, args.seeds))})")
        print(f"{where}, {mode} numerics; machine {head['machine']}; revision {head['git']}")
        print("\n".join(compare(head, earlier) if len(records) == 1 else tally(records, earlier)))
        if not args.no_record:
            with RECORD.open("a") as f:
                f.writelines(json.dumps(record, sort_keys=True) + "\n" for record in records)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Do this machine's rows agree with other machines' to the bit? One job per learner, under both numerics.

    python benchmarks/reproducibility.py               # native and portable, appended to reproducibility.jsonl
    python benchmarks/reproducibility.py --no-record

Each mode runs `dsbench run` on lasa/GShape seed 0 for every learner (a fresh store in a temporary folder, two
workers), and each job's fingerprint is a hash of its accuracy metrics' per-demo values (DTW, RMSE, Fréchet,
SEA, velocity RMSE, final distance, convergence: every number a fit's bits decide, timings left out). Every
mode's record (machine, revision, the code hashes of the rows' keys, fingerprints) is appended as one line to
benchmarks/reproducibility.jsonl, and compared with the records of other machines at the same code: under
``portable`` (dsbench/numerics.py) every fingerprint should agree on every x86-64 CPU with AVX2 and FMA, under
``native`` the fits may differ on a CPU of other vector width (an AVX-512 one against an AVX2 one).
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
DATASET, SEED = "lasa/GShape", 0
ACCURACY = ("dtw", "rmse", "frechet", "sea", "vrmse", "final", "convergence")
RECORD = Path(__file__).with_name("reproducibility.jsonl")


def fingerprint(values: dict) -> str:
    """A hash of a row's accuracy metrics, every per-demo value to the last bit (their float64 repr)."""
    picked = {k: [repr(float(v)) for v in values[k]] for k in ACCURACY if k in values}
    return hashlib.sha256(json.dumps(picked, sort_keys=True).encode()).hexdigest()[:16]


def run_mode(mode: str) -> dict:
    """Run the jobs under ``mode`` in a fresh store; the record of what they gave."""
    import pandas as pd

    from dsbench import provenance
    from dsbench.results import ResultsStore

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "dsbench.cli", "run", *(w for n in LEARNERS for w in ("-l", n)), "-d", DATASET,
               "-s", str(SEED), "--results", tmp, "-j", "2", "-q", "--numerics", mode]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"reproducibility.py: {' '.join(cmd[2:])} failed:\n{done.stderr}{done.stdout}")
        rows: pd.DataFrame = ResultsStore(tmp).load()
    jobs = {}
    for _, row in rows.sort_values("learner").iterrows():
        jobs[row["learner"]] = {"fingerprint": fingerprint(json.loads(row["values"])), "dtw": float(row["dtw"]),
                                "code": json.loads(row["code"])}
    return {"mode": mode, "machine": rows["machine"].iloc[0], "git": rows["git"].iloc[0], "date": provenance.now(),
            "dataset": DATASET, "seed": SEED, "jobs": jobs}


def compare(record: dict, earlier: list[dict]) -> list[str]:
    """Per job, the other machines whose record of the same mode and code agrees or differs; with none at this
    code, those whose record at other code gave the same bits (a change elsewhere in the code need not touch them)."""
    lines = []
    for learner, job in record["jobs"].items():
        same, other, elsewhere = set(), set(), set()
        for old in earlier:
            was = old["jobs"].get(learner)
            if old["mode"] != record["mode"] or old["machine"] == record["machine"] or not was:
                continue
            if was["code"] != job["code"]:
                if was["fingerprint"] == job["fingerprint"]:
                    elsewhere.add(f"{old['machine']} at {old.get('git', '?')}")
                continue
            (same if was["fingerprint"] == job["fingerprint"] else other).add(old["machine"])
        verdict = ("; ".join([*(f"same as {m}" for m in sorted(same)), *(f"DIFFERS from {m}" for m in sorted(other))])
                   if same or other else "no other machine's record at this code" +
                   "".join(f"; the same bits as {m} (other code)" for m in sorted(elsewhere)))
        lines.append(f"  {record['mode']:<9} {learner:<9} dtw {job['dtw']:10.6g}  {job['fingerprint']}  {verdict}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", nargs="+", default=["native", "portable"], choices=["native", "portable"])
    ap.add_argument("--no-record", action="store_true", help="print only; append nothing to reproducibility.jsonl")
    args = ap.parse_args(argv)
    earlier = [json.loads(line) for line in RECORD.read_text().splitlines() if line.strip()] if RECORD.exists() else []
    os.environ.pop("DSBENCH_NUMERICS", None)  # each mode is named on its run's command line
    for mode in args.modes:
        record = run_mode(mode)
        print(f"{DATASET} seed {SEED}, {mode} numerics; machine {record['machine']}; revision {record['git']}")
        print("\n".join(compare(record, earlier)))
        if not args.no_record:
            with RECORD.open("a") as f:
                f.write(json.dumps(record, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

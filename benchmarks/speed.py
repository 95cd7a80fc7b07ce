"""Issue 19's speed check, recorded: fit time and single-state query of the four learners against `linear`.

    python benchmarks/speed.py                # 2 runs of `dsbench bench` on lasa/GShape, appended to speed.jsonl
    python benchmarks/speed.py --runs 3 --no-record

Each run is one `dsbench bench -l linear -l il2s -l clf_gmr -l neum_gpr -d lasa/GShape` (the same code the
command runs, every learner fitted and timed in one process, one after the other); the query ratios compare
learners of the same run only. Every run's report (machine, revision, date, figures) is appended as one line
to benchmarks/speed.jsonl, so the figures a README quotes can be traced to the run that made them. Speed is
measured here, never asserted in tests: the machines are shared and noisy, so read medians, on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

LEARNERS = ("linear", "il2s", "clf_gmr", "neum_gpr")
DATASET = "lasa/GShape"
RECORD = Path(__file__).with_name("speed.jsonl")

#: issue 19's targets: (learner, figure, bound, what the bound is on)
TARGETS = (
    ("il2s", "fit_s", 20.0, "s"),
    ("il2s", "infer_ratio", 3.0, "x linear"),
    ("clf_gmr", "infer_us", 10.0, "us"),
    ("neum_gpr", "infer_us", 20.0, "us"),
)


def figures(report: dict) -> dict[str, dict[str, float]]:
    """{learner: {fit_s, infer_us, infer_ratio}} of one run; the ratio is to `linear` of the same run."""
    rows = {r["learner"]: r for r in report["learners"]}
    linear = rows["linear"]["infer_us"]
    return {name: {"fit_s": r["fit_s"], "infer_us": r["infer_us"], "infer_ratio": r["infer_us"] / linear}
            for name, r in rows.items()}


def summary(runs: list[dict]) -> str:
    """A table of every run's figures and their medians, and each target met or not (by every run)."""
    per_run = [figures(r) for r in runs]
    lines = [f"{DATASET}, {len(runs)} run(s); machine {runs[0]['machine']}; revision {runs[0]['git']}",
             f"{'learner':<10} {'figure':<12} " + " ".join(f"{'run ' + str(i + 1):>9}" for i in range(len(runs)))
             + f" {'median':>9}"]
    for name in LEARNERS:
        for key in ("fit_s", "infer_us", "infer_ratio"):
            values = [f[name][key] for f in per_run]
            lines.append(f"{name:<10} {key:<12} " + " ".join(f"{v:9.3g}" for v in values)
                         + f" {statistics.median(values):9.3g}")
    for name, key, bound, unit in TARGETS:
        values = [f[name][key] for f in per_run]
        verdict = "met" if all(v <= bound for v in values) else "NOT met"
        lines.append(f"target {name} {key} <= {bound:g} {unit}: {verdict} in {len(values)} run(s) "
                     f"(worst {max(values):.3g})")
    return "\n".join(lines)


def main(argv=None) -> int:
    from dsbench.bench import bench

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=2, help="bench runs, one after the other (default 2)")
    parser.add_argument("--no-record", action="store_true", help=f"print only; do not append to {RECORD.name}")
    args = parser.parse_args(argv)
    runs = []
    for _ in range(max(1, args.runs)):
        report = bench(list(LEARNERS), DATASET)
        runs.append(report)
        if not args.no_record:
            with RECORD.open("a") as out:
                out.write(json.dumps(report, separators=(",", ":")) + "\n")
    print(summary(runs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

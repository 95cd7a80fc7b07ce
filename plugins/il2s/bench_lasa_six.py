"""IL2S on lasa/six under protocol v1, with the reference figures of issue 3 beside it.

    python plugins/il2s/bench_lasa_six.py [--seed 0] [--param alpha=0.5 ...] [--json out.json]

Prints per-shape DTW, RMSE (mm), convergence, the worst reproduction's distance to the goal
after 5x the demo duration, fit time, single-state predict time and batch throughput, then the
means and the comparison with the better of the two reference runs per shape.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench.lasa import SIX, load_shape
from dsbench_il2s.learner import IL2S

#: Manek & Kolter's code under protocol v1, best of the two runs quoted in issue 3 (DTW, mm)
REFERENCE_DTW = {"Angle": 69, "CShape": 81, "GShape": 53, "PShape": 22, "Sshape": 99, "Worm": 36}
METRICS = ("dtw", "rmse", "final", "convergence", "convergence_random", "infer_us", "throughput")


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="an IL2S hyperparameter (JSON value), repeatable")
    parser.add_argument("--shapes", default=",".join(SIX))
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()
    params = {k: _value(v) for k, v in (p.split("=", 1) for p in args.param)}

    rows = []
    print(f"il2s {params or 'defaults'} seed {args.seed}")
    print(f"{'shape':8} {'dtw':>7} {'ref':>5} {'rmse':>6} {'conv':>5} {'worst':>9} {'fit_s':>6} {'us':>6} {'states/s':>9}")
    for shape in args.shapes.split(","):
        demos = load_shape(shape)
        t0 = time.perf_counter()
        learner = IL2S(seed=args.seed, **params).fit(demos)
        fit_s = time.perf_counter() - t0
        res = Evaluation(learner, demos, seed=args.seed, fit_s=fit_s).run({k: EVALUATORS[k] for k in METRICS})
        row = {"shape": shape, "fit_s": fit_s, "worst_final": max(res["final"]["values"]),
               **{k: res[k]["mean"] for k in METRICS}}
        rows.append(row)
        print(f"{shape:8} {row['dtw']:7.1f} {REFERENCE_DTW[shape]:5d} {row['rmse']:6.2f} {row['convergence']:5.3f} "
              f"{row['worst_final']:9.2e} {fit_s:6.1f} {row['infer_us']:6.1f} {row['throughput']:9.0f}", flush=True)

    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("dtw", "rmse", "convergence", "fit_s", "infer_us", "throughput")}
    wins = sum(r["dtw"] < REFERENCE_DTW[r["shape"]] for r in rows)
    within = sum(int(np.sum(np.asarray([r["worst_final"]]) <= 1.0)) for r in rows)
    print(f"{'mean':8} {mean['dtw']:7.1f} {np.mean([REFERENCE_DTW[r['shape']] for r in rows]):5.0f} {mean['rmse']:6.2f} "
          f"{mean['convergence']:5.3f} {'':9} {mean['fit_s']:6.1f} {mean['infer_us']:6.1f} {mean['throughput']:9.0f}")
    print(f"lower DTW than the reference on {wins} of {len(rows)} shapes; "
          f"all reproductions within 1 mm of the goal on {within} of {len(rows)} shapes")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"params": params, "seed": args.seed, "rows": rows, "mean": mean}, f, indent=1)


if __name__ == "__main__":
    main()

"""Score SEDS with its defaults on lasa/six under protocol v1.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python plugins/seds/bench_lasa_six.py [--seed N] [param=value ...]

Prints per-shape DTW, RMSE, convergence, fit time, single-state predict time and batch
throughput, then the means. Extra ``param=value`` pairs (JSON values) override the defaults.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench.lasa import SIX, load_shape
from dsbench_seds.learner import SEDS

METRICS = ("dtw", "rmse", "convergence", "fit_s", "infer_us", "throughput")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("params", nargs="*", help="param=value overrides, e.g. n_components=6")
    args = parser.parse_args()
    params = {k: json.loads(v) for k, v in (p.split("=", 1) for p in args.params)}
    torch.set_num_threads(1)
    print(f"SEDS({', '.join(f'{k}={v!r}' for k, v in params.items())}) seed {args.seed}, protocol v1")
    print(f"{'shape':8s} {'dtw mm':>9s} {'rmse mm':>9s} {'conv':>6s} {'fit s':>7s} {'infer us':>9s} {'states/s':>10s}")
    rows = []
    for shape in SIX:
        demos = load_shape(shape)
        learner = SEDS(seed=args.seed, verbose=False, **params)
        t0 = time.perf_counter()
        learner.fit(demos)
        fit = time.perf_counter() - t0
        scores = Evaluation(learner, demos, seed=args.seed, fit_s=fit).run({m: EVALUATORS[m] for m in METRICS})
        row = [scores[m]["mean"] for m in METRICS]
        rows.append(row)
        print(f"{shape:8s} {row[0]:9.1f} {row[1]:9.2f} {row[2]:6.3f} {row[3]:7.2f} {row[4]:9.1f} {row[5]:10.3g}", flush=True)
    mean = np.mean(rows, axis=0)
    print(f"{'mean':8s} {mean[0]:9.1f} {mean[1]:9.2f} {mean[2]:6.3f} {mean[3]:7.2f} {mean[4]:9.1f} {mean[5]:10.3g}")


if __name__ == "__main__":
    main()

"""Score neum_gpr on lasa/six under protocol v1: per-shape DTW, RMSE, convergence, fit time, query time.

    python plugins/neum_gpr/bench_lasa_six.py [--shapes GShape,Worm] [-p gamma=0.1 ...] [--json out.json]

Run it on a quiet machine for timings (OMP_NUM_THREADS=1; fit and predict are single-threaded here).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from dsbench import registry
from dsbench.evaluation import EVALUATORS, Evaluation

from dsbench_neum_gpr.learner import NeumGPR

COLUMNS = [("dtw", "DTW mm", "{:.1f}"), ("rmse", "RMSE mm", "{:.2f}"), ("convergence", "conv", "{:.3f}"),
           ("final", "final mm", "{:.3f}"), ("fit_s", "fit s", "{:.1f}"), ("infer_us", "predict us", "{:.0f}"),
           ("throughput", "batch states/s", "{:.3g}")]


def parse_params(items):
    params = {}
    for item in items:
        key, _, value = item.partition("=")
        params[key] = json.loads(value)
    return params


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shapes", default="", help="comma-separated LASA shapes (default: the lasa/six group)")
    ap.add_argument("-p", "--param", action="append", default=[], help="learner parameter, e.g. gamma=0.1")
    ap.add_argument("--json", help="also write the full results here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    datasets = registry.datasets()
    names = [f"lasa/{s}" for s in args.shapes.split(",")] if args.shapes else datasets.get("lasa/six")
    params = parse_params(args.param)
    print(f"neum_gpr {NeumGPR(**params).get_params()}")
    print(f"{'shape':10s}" + "".join(f"{title:>16s}" for _, title, _ in COLUMNS))
    results = {}
    for name in names:
        demos = datasets.get(name)()
        t0 = time.perf_counter()
        learner = NeumGPR(**params).fit(demos)
        fit_s = time.perf_counter() - t0
        res = Evaluation(learner, demos, seed=0, fit_s=fit_s).run(EVALUATORS)
        results[name] = res
        row = "".join(f"{fmt.format(res[key]['mean']):>16s}" for key, _, fmt in COLUMNS)
        print(f"{name.split('/')[-1]:10s}{row}", flush=True)
    means = {key: float(np.mean([r[key]["mean"] for r in results.values()])) for key, _, _ in COLUMNS}
    print(f"{'mean':10s}" + "".join(f"{fmt.format(means[key]):>16s}" for key, _, fmt in COLUMNS))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"params": NeumGPR(**params).get_params(), "results": results, "means": means}, f, indent=1)


if __name__ == "__main__":
    main()

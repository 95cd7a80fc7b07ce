"""CLF-GMR with default hyperparameters on lasa/six under protocol v1, next to the built-in
``linear`` baseline: per-shape DTW, RMSE, convergence, fit_s, infer_us, throughput, and the means.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 nice -n 10 python plugins/clf_gmr/bench_lasa_six.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from dsbench import lasa
from dsbench.baseline import LinearDS
from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench_clf_gmr.learner import CLFGMR

METRICS = ("dtw", "rmse", "convergence", "final", "fit_s", "infer_us", "throughput")


def score(learner, demos) -> dict[str, float]:
    t0 = time.perf_counter()
    learner.fit(demos)
    fit_s = time.perf_counter() - t0
    result = Evaluation(learner, demos, seed=0, fit_s=fit_s).run({m: EVALUATORS[m] for m in METRICS})
    return {m: result[m]["mean"] for m in METRICS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="also write the per-shape figures to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = {}
    print(f"{'shape':10s} {'DTW':>8s} {'RMSE':>7s} {'conv':>6s} {'fit s':>6s} {'us':>6s} {'states/s':>10s} | {'linear DTW':>10s} {'conv':>5s}")
    for shape in lasa.SIX:
        demos = lasa.load_shape(shape)
        ours, base = score(CLFGMR(), demos), score(LinearDS(), demos)
        rows[shape] = {"clf_gmr": ours, "linear": base}
        print(f"{shape:10s} {ours['dtw']:8.1f} {ours['rmse']:7.2f} {ours['convergence']:6.2f} {ours['fit_s']:6.1f} "
              f"{ours['infer_us']:6.1f} {ours['throughput']:10.0f} | {base['dtw']:10.1f} {base['convergence']:5.2f}", flush=True)
    mean = {k: {m: float(np.mean([rows[s][k][m] for s in rows])) for m in METRICS} for k in ("clf_gmr", "linear")}
    o, b = mean["clf_gmr"], mean["linear"]
    print(f"{'mean':10s} {o['dtw']:8.1f} {o['rmse']:7.2f} {o['convergence']:6.2f} {o['fit_s']:6.1f} "
          f"{o['infer_us']:6.1f} {o['throughput']:10.0f} | {b['dtw']:10.1f} {b['convergence']:5.2f}")
    beats = all(rows[s]["clf_gmr"]["dtw"] < rows[s]["linear"]["dtw"] for s in rows)
    print(f"lower DTW than linear on every shape: {beats}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"per_shape": rows, "mean": mean}, f, indent=2)


if __name__ == "__main__":
    main()

"""The `relu` ablation against the smooth ReLU, on one LASA shape: how smooth is f near the goal?

    python plugins/il2s/ablation_relu.py [--shape GShape] [--json out.json]

Three figure-ready measurements, for each activation (defaults otherwise):

* circle: f on circles of radius r round the goal, 3,600 points 0.1° apart; the largest change of
  f's direction between neighbours, in degrees. A C¹ field turns by O(0.1°) per step; a field
  with a discontinuous ∇V jumps by a finite angle however fine the circle.
* approach: each demo's Euler reproduction inside the last ``r_end`` of its way to the goal; the
  summed absolute turning of its heading (degrees) over the steps, and the largest single turn.
  A smooth field gives a curve that bends a little; chatter shows as large per-step turns.
* segment: along a segment through the goal region, the largest jump of ∇V between neighbours
  3e-4 of the workspace apart, relative to its typical size.
"""

import argparse
import json

import numpy as np

from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench.lasa import load_shape
from dsbench_il2s.learner import IL2S

RADII_FRACTION = (0.001, 0.01, 0.05)  # of the workspace size
APPROACH_FRACTION = 0.02  # the last 2 % of the workspace before the goal


def _heading_jumps(v: np.ndarray) -> np.ndarray:
    """Angles (degrees) between consecutive vectors."""
    a, b = v[:-1], v[1:]
    cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def measure(model, demos) -> dict:
    size = demos.workspace_size
    theta = np.radians(np.arange(3600) * 0.1)
    ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    circle = {}
    for frac in RADII_FRACTION:
        f = model.predict(frac * size * ring)
        circle[f"{frac:g}"] = float(_heading_jumps(np.vstack([f, f[:1]])).max())
    ev = Evaluation(model, demos)
    total, largest = [], []
    for rep in ev.reproductions:
        near = rep[np.linalg.norm(rep, axis=1) <= APPROACH_FRACTION * size]
        steps = np.diff(near, axis=0)
        steps = steps[np.linalg.norm(steps, axis=1) > 1e-9 * size]  # arrived: no heading left
        turns = _heading_jumps(steps) if len(steps) > 2 else np.zeros(1)
        total.append(float(turns.sum()))
        largest.append(float(turns.max()))
    half = 0.05 * size
    line = np.linspace([-half, -0.7 * half], [half, 0.9 * half], 20_001)
    gv = model.lyapunov_gradient(line)
    jump_gv = float(np.linalg.norm(np.diff(gv, axis=0), axis=1).max() / np.linalg.norm(gv, axis=1).mean())
    dtw = ev.run({"dtw": EVALUATORS["dtw"]})["dtw"]["mean"]
    return {"circle_max_turn_deg": circle, "approach_turning_deg": float(np.median(total)),
            "approach_max_turn_deg": float(np.max(largest)), "segment_jump_grad_v": jump_gv, "dtw": dtw}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shape", default="GShape")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    demos = load_shape(args.shape)
    rows = {}
    for kind in ("smooth_relu", "relu"):
        rows[kind] = row = measure(IL2S(activation=kind).fit(demos), demos)
        circle = ", ".join(f"r={k}: {v:.2f}°" for k, v in row["circle_max_turn_deg"].items())
        print(f"{kind:12} circle max turn of f ({circle}); approach: median total turning "
              f"{row['approach_turning_deg']:.1f}°, max single turn {row['approach_max_turn_deg']:.2f}°; "
              f"segment jump of ∇V {row['segment_jump_grad_v']:.2e}; DTW {row['dtw']:.1f} mm", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"shape": args.shape, **rows}, f, indent=1)


if __name__ == "__main__":
    main()

"""The `relu` ablation against the smooth ReLU, on one LASA shape: how smooth is f near the goal?

    python plugins/il2s/ablation_relu.py [--shape GShape]

Along a segment through the goal, 20,000 points apart by about 3e-4 of the workspace, prints the
largest jump of ∇V and of f between neighbours relative to their typical size (0 for a C¹ field
in the limit), and DTW of the reproductions.
"""

import argparse

import numpy as np

from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench.lasa import load_shape
from dsbench_il2s.learner import IL2S


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shape", default="GShape")
    args = parser.parse_args()
    demos = load_shape(args.shape)
    half = 0.05 * demos.workspace_size  # the last few percent of the motion
    line = np.linspace([-half, -0.7 * half], [half, 0.9 * half], 20_001)
    for kind in ("smooth_relu", "relu"):
        model = IL2S(activation=kind).fit(demos)
        gv, f = model.lyapunov_gradient(line), model.predict(line)
        jump_gv = np.linalg.norm(np.diff(gv, axis=0), axis=1).max() / np.linalg.norm(gv, axis=1).mean()
        jump_f = np.linalg.norm(np.diff(f, axis=0), axis=1).max() / np.linalg.norm(f, axis=1).mean()
        dtw = Evaluation(model, demos).run({"dtw": EVALUATORS["dtw"]})["dtw"]["mean"]
        print(f"{kind:12} max jump of ∇V {jump_gv:.2e}, of f {jump_f:.2e} (relative); DTW {dtw:.1f} mm")


if __name__ == "__main__":
    main()

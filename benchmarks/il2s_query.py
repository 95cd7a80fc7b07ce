"""IL2S's single-state query, one version of its kernel against another, in one process.

    python benchmarks/il2s_query.py                        # the installed kernel against `linear`
    git show f9bf370:plugins/il2s/dsbench_il2s/inference.py > /tmp/il2s_0.20.py
    python benchmarks/il2s_query.py /tmp/il2s_0.20.py      # 0.20's kernel beside the installed one

An IL2S model (the defaults, a short training: the query's cost depends on the networks' sizes, not on how
long they trained) and `linear` are fitted on lasa/GShape; each kernel file given (``inference.py`` of some
revision) is loaded as a module of its own and answers from the same weights. Timing alternates between
them, round by round, over the same 2000 states of the demos, so that a machine's drift (a VM's neighbours)
falls on all alike: each round's median of `predict` on one state, then the median over the rounds of each
kernel's ratio to `linear`'s. `dsbench bench` (benchmarks/speed.py) times the learners as users call them;
this script is for changing the kernel. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
import time
from pathlib import Path
from unittest import mock

# kernel files loaded under other module names must not meet each other's numba caches
os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="il2s_query_numba_"))

import numpy as np  # noqa: E402

from dsbench.baseline import LinearDS  # noqa: E402
from dsbench.evaluation import single_state_us  # noqa: E402
from dsbench.lasa import load_shape  # noqa: E402
from dsbench_il2s import inference, learner  # noqa: E402
from dsbench_il2s.learner import IL2S  # noqa: E402


def load_kernel(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def query_path(kernel, model: IL2S):
    """The model's query path built by the learner's own ``_query_path``, with ``kernel``'s QueryPath class."""
    with mock.patch.object(learner, "QueryPath", kernel.QueryPath):
        return model._query_path(model.state_dict())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kernels", nargs="*", type=Path, help="other versions of inference.py to time beside the installed one")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--epochs", type=int, default=30)
    args = parser.parse_args(argv)

    demos = load_shape("GShape")
    model = IL2S(epochs=args.epochs, candidates=1, checkpoints=1, warp_fallback=0).fit(demos)
    linear = LinearDS().fit(demos)
    kernels = {"installed": inference, **{str(p): load_kernel(p, f"il2s_kernel_{i}") for i, p in enumerate(args.kernels)}}
    paths = {name: query_path(kernel, model) for name, kernel in kernels.items()}
    states = np.concatenate([d.x for d in demos])
    reference = paths["installed"].predict(states[:500])
    for name, path in paths.items():
        worst = max(float(np.max(np.abs(path.predict(s[None]) - reference[i]))) for i, s in enumerate(states[:500]))
        print(f"{name}: largest difference from the installed kernel's batch answer on 500 states {worst:.3g}")

    times = {name: [] for name in ["linear", *paths]}
    t0 = time.perf_counter()
    for _ in range(args.rounds):
        times["linear"].append(single_state_us(linear, states))
        for name, path in paths.items():
            times[name].append(single_state_us(path, states))
    base = np.array(times["linear"])
    print(f"lasa/GShape, {args.rounds} rounds of 2000 single-state calls each ({time.perf_counter() - t0:.1f} s)")
    for name, values in times.items():
        values = np.array(values)
        print(f"{name:<40} median {np.median(values):6.3f} us   {np.median(values / base):5.2f}x linear")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

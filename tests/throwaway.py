"""A throw-away third-party plugin package, written to a temporary folder outside the repo.

It is found through a ``.dist-info`` entry point exactly as a pip-installed package would be.
"""

import textwrap
from pathlib import Path

PLUGIN_SOURCE = '''
import os
import time

import numpy as np

from dsbench import Learner
from dsbench.hookspecs import hookimpl


class Decay(Learner):
    """xd = -rate * x: stable, certified by V = |x|^2."""

    name = "decay"
    certified = True

    def __init__(self, *, rate: float = 1.0, seed: int = 0):
        self.rate = rate
        self.seed = seed

    @classmethod
    def warm_up(cls):
        if os.environ.get("THROWAWAY_WARM_UP"):  # a one-off cost per process (heavy imports), logged per pid
            with open(os.path.join(os.environ["THROWAWAY_WARM_UP"], str(os.getpid())), "a") as f:
                f.write("warm\\n")
            time.sleep(1.0)

    def fit(self, demos):
        self.dim_ = demos.dim
        if os.environ.get("THROWAWAY_PID_DIR"):  # lets a test find and kill the worker mid-job
            with open(os.path.join(os.environ["THROWAWAY_PID_DIR"], str(os.getpid())), "w"):
                pass
        if os.environ.get("THROWAWAY_SLOW_FIT"):
            time.sleep(float(os.environ["THROWAWAY_SLOW_FIT"]))
        return self

    def predict(self, x):
        return -self.rate * self.check_input(x)

    def lyapunov(self, x):
        x = self.check_input(x)
        return (x * x).sum(axis=1)

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class Boom(Decay):
    name = "boom"

    def fit(self, demos):
        raise RuntimeError("boom goes the learner")


class Sleepy(Decay):
    name = "sleepy"

    def fit(self, demos):
        time.sleep(600)
        return self


@hookimpl
def register_learners(register):
    register("decay", Decay)
    register("boom", Boom)
    register("sleepy", Sleepy)
'''


def make_package(root: Path, name: str = "dsbench_throwaway", source: str = PLUGIN_SOURCE, ep_name: str = "throwaway") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / f"{name}.py").write_text(textwrap.dedent(source))
    info = root / f"{name}-0.3.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.3.1\n")
    (info / "entry_points.txt").write_text(f"[dsbench]\n{ep_name} = {name}\n")
    (info / "top_level.txt").write_text(f"{name}\n")
    return root

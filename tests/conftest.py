import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args, env=None, cwd=None, timeout=600):
    """Run the dsbench CLI in a fresh interpreter, as a user would."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-m", "dsbench.cli", *map(str, args)], capture_output=True, text=True,
                          env=full_env, cwd=cwd, timeout=timeout)


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(autouse=True)
def _fresh_plugins():
    """Each test sees the plugin manager as a new process would."""
    from dsbench import plugins

    plugins.reset()
    yield
    plugins.reset()


def write_toy_dataset(folder: Path, n_demos: int = 3, samples: int = 120) -> Path:
    """The conformance suite's toy demos as CSV files, one per demo (a user's own dataset)."""
    import numpy as np

    from dsbench.testing import toy_demos

    folder.mkdir(parents=True, exist_ok=True)
    for i, d in enumerate(toy_demos(n_demos, samples)):
        np.savetxt(folder / f"demo{i}.csv", np.column_stack([d.t, d.x]), delimiter=",", header="t,x0,x1", comments="")
    return folder


@pytest.fixture
def toy_dataset(tmp_path):
    return write_toy_dataset(tmp_path / "toy")

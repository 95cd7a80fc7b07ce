import os
import subprocess
import sys
from pathlib import Path

import pytest

from dsbench.testing import write_toy_dataset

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


@pytest.fixture
def toy_dataset(tmp_path):
    return write_toy_dataset(tmp_path / "toy")

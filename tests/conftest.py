import os
import subprocess
import sys
from pathlib import Path

import pytest

from dsbench.testing import write_toy_dataset

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def benchmark_script():
    """Import a script of benchmarks/ (not a package) as a module, for its functions: ``benchmark_script("speed")``."""
    import importlib.util

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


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

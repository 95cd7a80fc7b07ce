"""dsbench's DTW kernel: tslearn's values bit for bit, compiled once per machine, and no import failure
where no cache folder is writable."""

import importlib.util
import json
import os
import subprocess
import sys
import warnings

import numba.core.config
import pytest

from dsbench import lasa, metrics
from dsbench.runner import load_dataset

# tslearn.metrics.dtw (tslearn 0.11.0) on these pairs, as float.hex: pinned so that this test does not
# pay tslearn's own compilation, which is what dsbench's kernel avoids
TSLEARN = {
    "GShape 0 vs 1": "0x1.ab159768037bep+6",
    "GShape 2 vs WShape 3": "0x1.b851262673a0ap+9",
    "grasp-pose 0 vs 1": "0x1.87b1a6119e51bp+2",
    "1-D": "0x1.3bdaf852dc44cp+6",
}


def test_dtw_is_tslearns_bit_for_bit():
    g, w = lasa.load_shape("GShape").demos, lasa.load_shape("WShape").demos
    pose = load_dataset("ur5e/grasp-pose").demos  # 6-D, demos of different lengths
    pairs = {"GShape 0 vs 1": (g[0].x, g[1].x), "GShape 2 vs WShape 3": (g[2].x, w[3].x),
             "grasp-pose 0 vs 1": (pose[0].x, pose[1].x), "1-D": (g[0].x[::7, 0], g[1].x[::5, 1])}
    assert {k: metrics.dtw(a, b).hex() for k, (a, b) in pairs.items()} == TSLEARN


CHILD = """
import json
import numpy as np
from dsbench import metrics
from dsbench.dtw_kernel import dtw_cost
from dsbench.frechet_kernel import frechet_dp
x = np.linspace(0.0, 1.0, 20).reshape(10, 2)
metrics.dtw(x, x[::-1]), metrics.frechet(x, x[::-1])
print(json.dumps({name: [sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values())]
                  for name, f in (("dtw", dtw_cost), ("frechet", frechet_dp))}))
"""


def test_a_second_process_loads_the_kernels_compiled_by_the_first(tmp_path):
    def fresh_process():
        env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
        out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=300,
                             check=True)
        return json.loads(out.stdout)

    assert fresh_process() == {"dtw": [0, 1], "frechet": [0, 1]}  # compiled, and written to NUMBA_CACHE_DIR
    assert fresh_process() == {"dtw": [1, 0], "frechet": [1, 0]}  # loaded: nothing compiled


def kernel_module(tmp_path):
    """A module using njit_cached in a folder whose __pycache__ cannot be made (a file is in its place),
    as in a read-only install."""
    (tmp_path / "__pycache__").write_text("")
    path = tmp_path / "kernel_here.py"
    path.write_text("from dsbench.jit import njit_cached\n\n\n@njit_cached()\ndef plus_one(x):\n    return x + 1\n")
    spec = importlib.util.spec_from_file_location("kernel_here", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.plus_one


def test_a_read_only_install_caches_in_the_user_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(numba.core.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "user"))
    (tmp_path / "pkg").mkdir()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback warning: numba found the user folder
        kernel = kernel_module(tmp_path / "pkg")
    assert kernel.stats.cache_path.startswith(str(tmp_path / "user" / "numba"))
    assert kernel(1) == 2


def test_no_writable_cache_folder_compiles_per_process(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(numba.core.config, "CACHE_DIR", str(tmp_path / "file" / "numba"))  # under a file
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "file" / "cache"))
    (tmp_path / "pkg").mkdir()
    with pytest.warns(RuntimeWarning, match="compiled again in every process .*NUMBA_CACHE_DIR"):
        kernel = kernel_module(tmp_path / "pkg")
    assert kernel(1) == 2

"""Which numeric code paths a job's libraries take: the machine's own (``native``) or the same on every x86-64 CPU
with AVX2 and FMA (``portable``).

The same code on the same data gives bit-identical rows on one machine, but torch's inductor (the vector width of
the C++ it generates: 8 floats with AVX2, 16 with AVX-512), ATen's vectorised kernels, MKL (torch's BLAS, which
picks its kernels by processor), OpenBLAS (numpy's and scipy's), numpy's own vectorised loops and numba (LLVM's
target) choose their code by the CPU they load on, and a reduction summed in another order rounds differently. A
trained network amplifies the last bit: a 2-core AVX2 VM and a 2-core AVX-512 VM of the same make gave other IL2S
fits on all 30 LASA shapes.
``portable`` pins each library to a code path that every such CPU runs alike, through the switches the libraries
document, read once when each loads: so it is chosen for fresh processes (the workers of ``dsbench run``), or
before Python starts (``DSBENCH_NUMERICS=portable``, applied when dsbench is first imported).

Checked (``make reproducibility``, benchmarks/reproducibility.jsonl): one job of each learner gave the same bits on
a 2-core AVX2 VM (AMD EPYC family 25) and a 2-core AVX-512 one (family 26), which natively differ in all but
``linear``. The price is MKL's conditional-numerical-reproducibility branch (``MKL_CBWR=COMPATIBLE``), slower than
its processor-specific kernels: an IL2S fit on lasa/GShape took 24.2 s against 17 on the AVX2 VM. The other
switches select what an AVX2 machine runs anyway.
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

from dsbench.errors import DsbenchError

MODES = ("native", "portable")
ENV = "DSBENCH_NUMERICS"



def _numpy_avx512() -> str:
    """numpy's names for its AVX-512 dispatch targets (numpy 2.4 grouped them by x86-64 level), read without
    importing numpy: the switch works only if set before numpy loads."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        release = tuple(int(p) for p in version("numpy").split(".")[:2])
    except (PackageNotFoundError, ValueError):
        release = (2, 4)
    if release >= (2, 4):
        return "X86_V4 AVX512_ICL AVX512_SPR"
    return "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"


#: the switches of ``portable``, each its library's own: ATen's kernels and inductor's vector width
#: (inductor follows ATEN_CPU_CAPABILITY), the flags inductor compiles with (-march=native otherwise), MKL's
#: reproducible branch, OpenBLAS's kernels, numba's target CPU and its features (numba adds the host's, AVX-512
#: among them, to a named CPU unless told its features: "" takes the named CPU's own), numpy's own SIMD loops
#: (exp, log, sums: their AVX-512 versions round otherwise)
PINS = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "TORCHINDUCTOR_CPP_MARCH": "haswell",
    "MKL_CBWR": "COMPATIBLE",
    "OPENBLAS_CORETYPE": "Haswell",
    "NUMBA_CPU_NAME": "haswell",
    "NUMBA_CPU_FEATURES": "",
    "NPY_DISABLE_CPU_FEATURES": _numpy_avx512(),
}

#: the libraries that read PINS when they load: once one of them is loaded, this process can no longer change
LIBRARIES = ("numpy", "torch", "numba", "scipy")


def check_mode(mode: str, where: str = "numerics") -> str:
    if mode not in MODES:
        raise DsbenchError(f"{where} must be one of {', '.join(MODES)}, got {mode!r}")
    return mode


def requested() -> str:
    """The mode the environment asks for (``DSBENCH_NUMERICS``; native when unset)."""
    return check_mode(os.environ.get(ENV) or "native", ENV)


def supported(cpuinfo: str | None = None, machine: str | None = None) -> str | None:
    """None if this machine can run ``portable``, else why not (an x86-64 CPU with AVX2 and FMA is needed)."""
    machine = machine or platform.machine()
    if machine.lower() not in ("x86_64", "amd64"):
        return f"portable numerics need an x86-64 CPU (this one is {machine})"
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return None  # no /proc (not Linux): the libraries' switches are the same; trust them
    flags = set()
    for line in cpuinfo.splitlines():
        if line.partition(":")[0].strip() == "flags":
            flags = set(line.partition(":")[2].split())
            break
    missing = [f for f in ("avx2", "fma") if f not in flags]
    return f"portable numerics need a CPU with AVX2 and FMA (this one lacks {', '.join(missing)})" if missing else None


def environment(mode: str) -> dict[str, str]:
    """The variables a process started now must carry to run ``mode`` (for a worker's environment)."""
    check_mode(mode)
    if mode == "native":
        return {ENV: "native"}
    why = supported()
    if why:
        raise DsbenchError(why)
    return {ENV: "portable", **PINS}


def worker_environment(mode: str) -> tuple[dict[str, str], list[str]]:
    """(variables to set, variables to remove) in the environment a worker of ``mode`` starts with: a native
    worker of a portable driver (one started with DSBENCH_NUMERICS=portable) drops the pins it would inherit."""
    unset = list(PINS) if mode == "native" and current() == "portable" else []
    return environment(mode), unset


def conflicts(env=None) -> list[str]:
    """The pins a portable process's environment overrides with other values (they would make it another mode)."""
    env = os.environ if env is None else env
    return [f"{k}={env[k]}" for k, v in PINS.items() if k in env and env[k] != v]


#: why this process could not take the pins DSBENCH_NUMERICS asked for (None: it did, or was not asked)
PROBLEM: str | None = None


def apply_requested() -> None:
    """Called when dsbench is first imported: with ``DSBENCH_NUMERICS=portable``, put the pins in this process's
    environment, provided none of the libraries that read them has loaded yet. Otherwise the process stays
    native and says why in ``PROBLEM`` (a portable run refuses to start with it; no import fails)."""
    global PROBLEM
    PROBLEM = None
    if os.environ.get(ENV) != "portable" or current() == "portable":
        return
    clash = conflicts()
    loaded = [m for m in LIBRARIES if m in sys.modules]
    if clash:
        PROBLEM = f"{ENV}=portable, but the environment sets {', '.join(clash)}: unset them"
    elif loaded:
        PROBLEM = f"{ENV}=portable came after {', '.join(loaded)} had loaded: set it before Python starts"
    else:
        PROBLEM = supported()
    if PROBLEM is None:
        os.environ.update(PINS)


def current() -> str:
    """The mode this process runs: portable when every pin is in its environment as set, native otherwise."""
    return "portable" if all(os.environ.get(k) == v for k, v in PINS.items()) else "native"

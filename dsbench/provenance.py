"""Where a result came from: package versions, git revision, machine, date."""

from __future__ import annotations

import datetime
import functools
import hashlib
import importlib
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path


@functools.lru_cache(maxsize=None)
def _distributions() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


@functools.lru_cache(maxsize=None)
def distribution_of(module: str) -> tuple[str, str] | None:
    """(distribution name, version) that provides the top-level package of ``module``."""
    top = module.split(".")[0]
    names = _distributions().get(top, [])
    if not names:
        return None
    try:
        return names[0], importlib.metadata.version(names[0])
    except importlib.metadata.PackageNotFoundError:
        return None


def versions_for(cls) -> dict[str, str]:
    from dsbench import __version__

    out = {"dsbench": __version__}
    dist = distribution_of(cls.__module__)
    if dist is not None and dist[0] != "dsbench":
        out[dist[0]] = dist[1]
    return out


#: dsbench modules that only present or transport results: editing them cannot change a row, so
#: they stay out of the code hash (everything else in the package, protocol and sim included, is in)
PRESENTATION_ONLY = ("cli.py", "__main__.py", "leaderboard.py", "stats.py", "report", "figures", "executors",
                     "provenance.py", "results.py", "bench.py", "testing.py", "errors.py")


def _hash_tree(root: Path, skip=()) -> str:
    """sha256 over every .py file below ``root`` (relative path and bytes), in a fixed order."""
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root)
        if rel.parts[0] in skip or "__pycache__" in rel.parts:
            continue
        h.update(rel.as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def package_hash(module: str) -> str:
    """Hash of the source files of the top-level package that holds ``module``.

    The results cache keys on this rather than on version strings alone: a plugin edited without
    a version bump, or bumped but not reinstalled, would otherwise be served its old rows.
    """
    top = module.split(".")[0]
    pkg = importlib.import_module(top)
    paths = list(getattr(pkg, "__path__", []))
    if not paths:  # a single-module distribution
        return hashlib.sha256(Path(pkg.__file__).read_bytes()).hexdigest()[:16]
    skip = PRESENTATION_ONLY if top == "dsbench" else ()
    return _hash_tree(Path(paths[0]), skip)


def code_hashes(*modules: str) -> dict[str, str]:
    """{top-level package: source hash} for dsbench and the packages of ``modules``."""
    tops = sorted({"dsbench", *(m.split(".")[0] for m in modules)})
    return {top: package_hash(top) for top in tops}


def demos_fingerprint(demos) -> str:
    """Content hash of a loaded DemoSet (every demo's t, x, xd, and the units): a dataset whose
    files are regenerated, or a path that now holds other data, is a different dataset."""
    import numpy as np

    h = hashlib.sha256(repr((demos.dim, tuple(demos.units), tuple(demos.coord_units))).encode())
    for d in demos:
        for a in (d.t, d.x, d.xd):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


#: paths of generated outputs (git pathspecs), left out of the dirty check of ``git_revision``: the tables, the
#: gallery, and the records that ``make bench`` and ``make reproducibility`` append to (a run started after a bench was
#: marked dirty by it)
GENERATED = (":(exclude)leaderboards/*.md", ":(exclude)leaderboards/*.csv", ":(exclude)docs/gallery",
             ":(exclude)benchmarks/speed.jsonl", ":(exclude)benchmarks/reproducibility.jsonl")


@functools.lru_cache(maxsize=None)
def git_revision() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        # generated tables and figures are outputs, not code: rewriting them does not make a checkout dirty
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", ".", *GENERATED],
            capture_output=True, text=True, timeout=5,
        ).stdout.strip()
        return out + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@functools.lru_cache(maxsize=None)
def machine() -> str:
    """This machine in a line: host, CPU, cores, Python, and what picks the numeric code paths.

    The CPU's family, model and widest vector instructions (AVX-512, AVX2), and the kernels OpenBLAS chose
    for it, decide the last digits of BLAS products and compiled loops: the same code on the same data
    gives bit-identical rows on one machine, and may differ in those digits (a sensitive fit more) on
    another whose model name, as a VM reports it ("AMD EPYC"), reads the same."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    line = f"{platform.node()} | {cpu_line(text, platform.processor() or platform.machine())} | {os.cpu_count()} cores"
    line += f" | Python {platform.python_version()}"
    blas = _openblas_kernels()
    return line + (f" | OpenBLAS {blas}" if blas else "")


def cpu_line(cpuinfo: str, fallback: str) -> str:
    """The first processor of a /proc/cpuinfo text: "model name (family F model M, AVX-512|AVX2)"."""
    info = {}
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
        if key.strip() == "flags":  # the first processor's block is enough
            break
    flags = set(info.get("flags", "").split())
    detail = [f"family {info['cpu family']} model {info['model']}"] if "cpu family" in info and "model" in info else []
    detail += ["AVX-512"] if "avx512f" in flags else ["AVX2"] if "avx2" in flags else []
    cpu = info.get("model name", fallback)
    return f"{cpu} ({', '.join(detail)})" if detail else cpu


def _openblas_kernels() -> str | None:
    """The kernel family OpenBLAS picked at load time (numpy's, scipy's), e.g. "Haswell"; None if unknown."""
    try:
        import numpy  # noqa: F401  (threadpoolctl lists only libraries already loaded)
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    found = sorted({i.get("architecture") for i in threadpool_info() if i.get("internal_api") == "openblas"} - {None})
    return "/".join(found) or None


def now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")

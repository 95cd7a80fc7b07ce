"""Load a user's own demonstrations from CSV or NPZ files.

Layouts (columns, or arrays in an NPZ):

* ``t, x0 .. x{d-1}`` and optionally ``xd0 .. xd{d-1}`` (velocities; else finite differences);
* optionally a ``demo`` column that splits one file into several demos (in order of appearance);
* a folder loads every ``*.csv`` / ``*.npz`` in it, sorted by name, one demo per file (or
  several, with a ``demo`` column).

Positions are in the source frame; the goal is given or the mean of the demos' last states.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np

from dsbench.data import DemoSet, demo_set
from dsbench.errors import DataError

SUFFIXES = (".csv", ".npz")


def _columns(names: list[str], where: str) -> tuple[list[str], list[str]]:
    if "t" not in names:
        raise DataError(f"{where}: missing column 't' (need t, x0..x{{d-1}}, optional xd0.., demo)")
    xs = sorted((n for n in names if re.fullmatch(r"x\d+", n)), key=lambda n: int(n[1:]))
    if not xs:
        raise DataError(f"{where}: missing columns x0..x{{d-1}}")
    for i, name in enumerate(xs):
        if name != f"x{i}":
            raise DataError(f"{where}: missing column 'x{i}' (found {', '.join(xs)})")
    xds = [f"xd{i}" for i in range(len(xs))]
    present = [n for n in xds if n in names]
    if present and len(present) != len(xds):
        missing = next(n for n in xds if n not in names)
        raise DataError(f"{where}: missing column {missing!r} (velocities must have all {len(xs)} columns or none)")
    return xs, xds if present else []


def _split(table: dict[str, np.ndarray], where: str) -> list[tuple]:
    names = list(table)
    xs, xds = _columns(names, where)
    n = len(table["t"])
    for name in ["t", *xs, *xds]:
        if len(table[name]) != n:
            raise DataError(f"{where}: ragged columns: {name!r} has {len(table[name])} rows, 't' has {n}")
    t = _numeric(table["t"], "t", where)
    x = np.column_stack([_numeric(table[c], c, where) for c in xs])
    xd = np.column_stack([_numeric(table[c], c, where) for c in xds]) if xds else None
    if "demo" not in table:
        return [(t, x, xd, where)]
    ids = np.asarray(table["demo"])
    out = []
    _, first = np.unique(ids, return_index=True)
    for k in ids[np.sort(first)]:
        rows = np.nonzero(ids == k)[0]
        out.append((t[rows], x[rows], None if xd is None else xd[rows], f"{where}: demo {k}"))
    return out


def _numeric(col, name: str, where: str) -> np.ndarray:
    try:
        return np.asarray(col, dtype=float)
    except (TypeError, ValueError):
        for row, value in enumerate(col):
            try:
                float(value)
            except (TypeError, ValueError):
                raise DataError(f"{where}: line {row + 2}, column {name!r}: not a number ({value!r})") from None
        raise


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    import pandas as pd

    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise DataError(f"{path}: unreadable CSV ({type(exc).__name__}: {str(exc).strip()})") from None
    df.columns = [str(c).strip() for c in df.columns]
    return {c: df[c].to_numpy() for c in df.columns}


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{path}: unreadable NPZ ({type(exc).__name__}: {exc})") from None
    table = {}
    for key, arr in arrays.items():
        if key == "x" or key == "xd":
            arr = arr.reshape(len(arr), -1)
            for i in range(arr.shape[1]):
                table[f"{key}{i}"] = arr[:, i]
        else:
            table[key] = arr.reshape(-1)
    return table


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in SUFFIXES)
        if not files:
            raise DataError(f"{path}: folder holds no .csv or .npz demonstration files")
        return files
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    if path.suffix.lower() not in SUFFIXES:
        raise DataError(f"{path}: unsupported file type {path.suffix!r} (use .csv or .npz)")
    return [path]


def load_path(path, *, goal=None, units=("m", "s"), name: str | None = None) -> DemoSet:
    """A DemoSet from a CSV/NPZ file or a folder of them; errors name the file, demo, row, field."""
    path = Path(path)
    raw = []
    for f in _files(path):
        table = _read_csv(f) if f.suffix.lower() == ".csv" else _read_npz(f)
        raw.extend(_split(table, str(f)))
    return demo_set(name or str(path), raw, goal=goal, units=units, source=str(path))


def content_hash(path) -> str:
    """Hash of the files behind a path dataset: the cache key changes when the data does."""
    h = hashlib.sha256()
    for f in _files(Path(path)):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]

"""Load a user's own demonstrations from CSV or NPZ files.

Layouts (columns, or arrays in an NPZ):

* ``t, x0 .. x{d-1}`` and optionally ``xd0 .. xd{d-1}`` (velocities; else finite differences);
* optionally a ``demo`` column that splits one file into several demos (in order of appearance);
* a folder loads every ``*.csv`` / ``*.npz`` in it, sorted by name, one demo per file (or
  several, with a ``demo`` column);
* a CSV in ur_rtde's recording layout, told by its header (``timestamp``, ``actual_TCP_pose_0..5``
  ...; a real arm's, or one written by ``dsbench record``): a file or a folder of them loads as
  the ``ur5e/grasp`` datasets do, the TCP position in the goal frame (m, s); see
  :mod:`dsbench.ur5e.datasets`.

Positions are in the source frame; the goal is given or the mean of the demos' last states.
"""

from __future__ import annotations

import re
import zipfile
import zlib
from pathlib import Path

import numpy as np

from dsbench.data import DemoSet, at_sample, demo_set
from dsbench.errors import DataError
from dsbench.files import read_csv

SUFFIXES = (".csv", ".npz")


def _columns(names: list[str], where: str) -> tuple[list[str], list[str]]:
    if "t" not in names:
        raise DataError(f"{where}: missing column 't' (need t, x0..x{{d-1}}, optional xd0.., demo; "
                        "or a ur_rtde recording with timestamp, actual_TCP_pose_0..5)")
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


def _split(table: dict[str, np.ndarray], lines: np.ndarray | None, where: str) -> list[tuple]:
    """(t, x, xd, label, lines) per demo; ``lines`` holds each row's file line (CSV only)."""
    xs, xds = _columns(list(table), where)
    n = len(table["t"])
    for name in ["t", *xs, *xds, *(["demo"] if "demo" in table else [])]:
        if len(table[name]) != n:
            raise DataError(f"{where}: ragged columns: {name!r} has {len(table[name])} rows, 't' has {n}")
    if "demo" in table:
        ids = np.asarray(table["demo"])
        _, first = np.unique(ids, return_index=True)
        groups = [(np.nonzero(ids == k)[0], f"{where}: demo {k}") for k in ids[np.sort(first)]]
    else:
        groups = [(np.arange(n), where)]
    out = []
    for rows, label in groups:  # split first, so a bad value is named by its demo's sample
        at = None if lines is None else lines[rows]
        t = _numeric(table["t"][rows], "t", label, at)
        x = np.column_stack([_numeric(table[c][rows], c, label, at) for c in xs])
        xd = np.column_stack([_numeric(table[c][rows], c, label, at) for c in xds]) if xds else None
        out.append((t, x, xd, label, at))
    return out


def _numeric(col, name: str, where: str, lines) -> np.ndarray:
    try:
        return np.asarray(col, dtype=float)
    except (TypeError, ValueError):
        for row, value in enumerate(col):
            try:
                float(value)
            except (TypeError, ValueError):
                raise DataError(f"{where}: {at_sample(row, lines)}, column {name!r}: "
                                f"not a number ({str(value)!r})") from None
        raise


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    df = read_csv(path)
    return {c: df[c].to_numpy() for c in df.columns}, df.index.to_numpy()


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], None]:
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise ValueError("a single array, not an archive of named arrays t, x")
        with npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:  # truncated or not an NPZ
        raise DataError(f"{path}: unreadable NPZ ({type(exc).__name__}: {exc})") from None
    table = {}
    for key, arr in arrays.items():
        if arr.ndim == 0:
            raise DataError(f"{path}: array {key!r} is a single value; t, x (and xd, demo) must be arrays")
        if key == "x" or key == "xd":
            arr = arr.reshape(len(arr), -1)
            for i in range(arr.shape[1]):
                table[f"{key}{i}"] = arr[:, i]
        else:
            table[key] = arr.reshape(-1)
    return table, None  # no file lines in a binary file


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
    """A DemoSet from a CSV/NPZ file or a folder of them; errors name the file, demo, sample, field.

    ur_rtde recordings load with :func:`dsbench.ur5e.datasets.load_recordings`; for them ``goal``,
    if given, is the goal TCP pose (a UR pose in the base frame) and the units are m and s.
    """
    from dsbench.ur5e import datasets as ur5e  # lazily: the sim's modules are heavy

    path = Path(path)
    files = _files(path)
    recordings = [f for f in files if ur5e.is_recording(f)]
    if recordings:
        others = [f for f in files if f not in recordings]
        if others:
            raise DataError(f"{path}: mixes ur_rtde recordings ({recordings[0].name}) with t, x0.. demonstration "
                            f"files ({others[0].name}); put them in separate folders")
        if tuple(units) != ("m", "s"):
            raise DataError(f"{path}: ur_rtde recordings are in m and s; units {'/'.join(units)} do not apply")
        return ur5e.load_recordings(path, name=name, goal=goal)
    raw = []
    for f in files:
        raw.extend(_split(*(_read_csv(f) if f.suffix.lower() == ".csv" else _read_npz(f)), str(f)))
    return demo_set(name or str(path), raw, goal=goal, units=units, source=str(path))

"""Files: what dsbench writes (models, results rows, leaderboards, figures) whole or not at all, and
the CSV reader that keeps each row's line number for messages."""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from dsbench.errors import DataError


def atomic_write(path, write) -> None:
    """Call ``write(f)`` on a temporary file in the same folder, then rename it to ``path``: a reader
    (or a run killed half-way) never sees half a file. The file gets the mode ``open`` would give it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~_umask())  # mkstemp made it 0600, private to its owner
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise



def atomic_write_text(path, text: str) -> Path:
    """``atomic_write`` of a text (UTF-8); returns the path."""
    atomic_write(path, lambda f: f.write(text.encode()))
    return Path(path)


def _umask() -> int:
    # the only way to read the umask is to set it; the stand-in meanwhile is the strict 077, never a looser one
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def read_csv(path) -> "pd.DataFrame":
    """A CSV file as a DataFrame whose index is each row's line in the file (1-based), for messages.

    pandas skips blank lines; they are counted here so that a line number points at the right line.
    """
    import pandas as pd

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
        df = pd.read_csv(io.StringIO(text), skipinitialspace=True)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise DataError(f"{path}: unreadable CSV ({type(exc).__name__}: {str(exc).strip()})") from None
    df.columns = [str(c).strip() for c in df.columns]
    lines = [n for n, line in enumerate(text.splitlines(), 1) if line.strip()][1:]  # after the header
    df.index = lines if len(lines) == len(df) else np.arange(len(df)) + 2  # (quoted line breaks: approximate)
    return df


def json_text(obj, default=None) -> str:
    """JSON text with NaN and ±inf as null (bare NaN is not JSON; most readers refuse it) and numpy
    scalars as Python numbers; ``default`` as in ``json.dumps`` for anything else."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.generic):
            return clean(v.item())
        return v

    return json.dumps(clean(obj), indent=2, allow_nan=False, default=default)

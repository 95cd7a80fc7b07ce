"""The results store: one parquet file per finished job, written atomically, keyed by cache key.

Layout under the results folder::

    rows/<key>.parquet     one tidy row per job (ok or failed); never half-written
    models/<sha256>.npz    fitted models, content-hashed, referenced by the rows' ``model`` column

A job whose row exists is finished and never rerun (``--retry-failed`` reruns failed ones).
A run killed at any point leaves only whole rows; the restart runs exactly the missing jobs.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import pandas as pd

from dsbench.errors import DsbenchError
from dsbench.files import atomic_write

DEFAULT_DIR = Path("results")


class ResultsStore:
    def __init__(self, root=DEFAULT_DIR):
        self.root = Path(root)
        self.rows_dir = self.root / "rows"
        self.models_dir = self.root / "models"

    def ensure(self) -> "ResultsStore":
        self.rows_dir.mkdir(parents=True, exist_ok=True)
        self.models_dir.mkdir(parents=True, exist_ok=True)
        return self

    def _row_path(self, key: str) -> Path:
        return self.rows_dir / f"{key}.parquet"

    def status(self, key: str) -> str | None:
        path = self._row_path(key)
        if not path.exists():
            return None
        try:
            return str(pd.read_parquet(path, columns=["status"])["status"].iloc[0])
        except Exception:
            return None  # unreadable: treat as missing, the job reruns and replaces it

    def write_row(self, row: dict) -> Path:
        self.ensure()
        frame = pd.DataFrame([row])
        path = self._row_path(row["key"])

        def write(f):
            buf = io.BytesIO()
            frame.to_parquet(buf, index=False)
            f.write(buf.getvalue())

        atomic_write(path, write)
        return path

    def load(self) -> pd.DataFrame:
        """All rows as one DataFrame (empty when the store has none)."""
        if not self.rows_dir.is_dir():
            raise DsbenchError(f"no results in {self.root} (run `dsbench run` first, or pass --results DIR)")
        frames = []
        for path in sorted(self.rows_dir.glob("*.parquet")):
            try:
                frames.append(pd.read_parquet(path))
            except Exception as exc:
                raise DsbenchError(f"results row {path} is unreadable ({type(exc).__name__}); delete it to rerun that job") from None
        if not frames:
            raise DsbenchError(f"no results in {self.root} (run `dsbench run` first, or pass --results DIR)")
        return pd.concat(frames, ignore_index=True)

    def store_model(self, data: bytes) -> Path:
        """Write a model file's bytes under models/<sha256>.npz (atomically); returns the path."""
        self.ensure()
        final = self.models_dir / f"{hashlib.sha256(data).hexdigest()}.npz"
        if not final.exists():
            atomic_write(final, lambda f: f.write(data))
        return final


def decode(row, column: str):
    """A JSON column of a results row, decoded."""
    value = row[column]
    return json.loads(value) if isinstance(value, str) and value else {}

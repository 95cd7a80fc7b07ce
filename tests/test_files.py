"""Files dsbench writes are whole or absent, and get the mode the user's umask gives (not mkstemp's 0600)."""

import os
import stat

import pytest

from dsbench.baseline import LinearDS
from dsbench.files import atomic_write
from dsbench.results import ResultsStore
from dsbench.testing import toy_demos


@pytest.fixture
def umask():
    saved = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(saved)


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_write_honours_the_umask(tmp_path, umask, mask, expected):
    umask(mask)
    atomic_write(tmp_path / "a.txt", lambda f: f.write(b"x"))
    assert mode(tmp_path / "a.txt") == expected
    assert os.umask(mask) == mask, "the umask is left as it was"


def test_models_and_rows_are_readable_by_others_under_umask_022(tmp_path, umask):
    umask(0o022)
    model = LinearDS().fit(toy_demos()).save(tmp_path / "model.npz")
    store = ResultsStore(tmp_path / "r")
    row = store.write_row({"key": "k", "status": "ok"})
    stored = store.store_model(model.read_bytes())
    assert [mode(p) for p in (model, row, stored)] == [0o644] * 3


def test_a_failed_write_leaves_neither_the_file_nor_a_temporary(tmp_path):
    (tmp_path / "keep.txt").write_bytes(b"old")

    def fail(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "keep.txt", fail)
    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "new.txt", fail)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]
    assert (tmp_path / "keep.txt").read_bytes() == b"old"

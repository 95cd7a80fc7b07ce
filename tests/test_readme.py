"""The README's sections for plugin authors say what the code does: its example conforms, and the
data model and the results row it documents are the ones in the code."""

import dataclasses
import inspect
import re
from pathlib import Path

import pytest

from dsbench.data import Demo, DemoSet
from dsbench.learner import Learner
from dsbench.results import ResultsStore
from dsbench.runner import Job, _row
from dsbench.testing import check_learner

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def section(title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", README, re.S | re.M)
    assert match, f"README has no section {title!r}"
    return match.group(1)


def test_the_plugin_example_conforms_and_uses_the_public_input_check():
    code = re.search(r"```python\n# my_ds/learner.py\n(.*?)\n# my_ds/plugin.py", section("Adding a learner"), re.S).group(1)
    assert "self.check_input(x)" in code and "_check_input" not in README
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    check_learner(namespace["MyDS"])


def test_check_input_is_public_and_documented():
    assert callable(getattr(Learner, "check_input", None)) and not hasattr(Learner, "_check_input")
    text = section("Adding a learner")
    for point in ("has a default", "sets `dim_`", "`name` is the registered name", "Subclass `dsbench.Learner`"):
        assert point in text


def _public(cls) -> set[str]:
    fields = {f.name for f in dataclasses.fields(cls)}
    members = {n for n, _ in inspect.getmembers(cls) if not n.startswith("_")}
    return fields | members


@pytest.mark.parametrize("cls", [Demo, DemoSet])
def test_every_field_and_helper_of_the_data_model_is_documented(cls):
    text = section("Adding a learner")
    missing = sorted(n for n in _public(cls) if f"`{n}`" not in text and f"`{n}(" not in text)
    assert not missing, f"README's plugin section does not mention {cls.__name__}.{', '.join(missing)}"


def test_results_schema_documents_every_column_of_a_row(tmp_path):
    table = section("Results schema")
    documented = set(re.findall(r"^\| `([^`]+)` \|", table, re.M))
    metric = {"mean": 1.0, "std": 0.0, "values": [1.0], "unit": "mm"}
    result = {"status": "ok", "metrics": {"rmse": metric, "dtw_rad": metric}, "params_full": {"gain": 1.0}}
    row = _row(Job("linear", "lasa/GShape", 0), result, 1.0, ResultsStore(tmp_path))
    patterns = {"rmse": "<metric>", "rmse_std": "<metric>_std", "dtw_rad": "<metric>_<unit>",
                "dtw_rad_std": "<metric>_<unit>"}
    missing = sorted(c for c in row if patterns.get(c, c) not in documented)
    assert not missing, f"README's results schema lacks {missing}"
    stale = sorted(documented - set(row) - set(patterns.values()))
    assert not stale, f"README's results schema documents columns a row does not have: {stale}"

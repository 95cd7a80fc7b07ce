"""`dsbench report` and `dsbench plot`: the page holds the leaderboard in rank order, the failed jobs
and their reasons, links that resolve, pictures that decode; a UR5e store gets its outcome table and
TCP paths; bad input is one line, exit status 2, nothing half-written. (In a browser: test_report_browser.py.)
"""

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dsbench import __version__, cli, leaderboard, plugins, registry
from dsbench.hookspecs import hookimpl
from dsbench.learner import Learner, read_model_file
from dsbench.report import assets
from dsbench.results import ResultsStore
from dsbench.runner import Job, _row
from dsbench.testing import write_toy_dataset

from test_cli import one_error_line

CLF_FAST = ["-p", "clf_gmr.n_restarts=1", "-p", "clf_gmr.max_iter=50", "-p", "clf_gmr.n_components=3"]


class Boom(Learner):
    """A learner whose fit always fails: the report's failed job."""

    name = "boom"

    def __init__(self, *, seed: int = 0):
        self.seed = seed

    def fit(self, demos):
        raise RuntimeError("diverged: the fit blew up at step 3")

    def predict(self, x):
        return -self.check_input(x)

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class BoomPlugin:
    @hookimpl
    def register_learners(self, register):
        register("boom", Boom)


def run(capsys, *args):
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


def lasa_like_store(root: Path) -> Path:
    """A real store made by `dsbench run` in this process: linear and clf_gmr (quick settings) on a toy
    2-D dataset, and the learner `boom`, whose job fails."""
    toy = write_toy_dataset(root / "toy")
    store = root / "results"
    pm = plugins.get_plugin_manager()
    pm.register(BoomPlugin(), name="report-boom")
    registry.reset()
    try:
        common = ["-d", toy, "--executor", "inline", "--results", store, "-q"]
        assert cli.main([str(a) for a in ["run", "-l", "linear", "-s", "0", *common]]) == 0
        assert cli.main([str(a) for a in ["run", "-l", "clf_gmr", "-s", "0", *CLF_FAST, *common]]) == 0
        assert cli.main([str(a) for a in ["run", "-l", "boom", "-s", "0", *common]]) == 1
    finally:
        pm.unregister(name="report-boom")
        registry.reset()
    return store


def ur5e_store(root: Path, runs: list[dict]) -> tuple[Path, Path]:
    """A UR5e store of one row as the runner writes it (the model a real linear fit on ur5e/grasp,
    the run records given; metrics made up, as no sweep ran) and the model file."""
    from dsbench.runner import load_dataset

    demos = load_dataset("ur5e/grasp")
    model = registry.learners().get("linear")().fit(demos)
    model_path = model.save(root / "grasp.npz")
    success = [float(r["outcome"] == "success") for r in runs]
    metrics = {"task_success": {"mean": float(np.mean(success)), "std": float(np.std(success)), "values": success,
                                "unit": "fraction"},
               "dtw": {"mean": 0.01, "std": 0.0, "values": [0.01], "unit": "m"}}
    result = {"status": "ok", "metrics": metrics, "details": {"runs": runs}, "model_bytes": model_path.read_bytes(),
              "params_full": model.get_params()}
    store = ResultsStore(root / "ur5e")
    store.write_row(_row(Job("linear", "ur5e/grasp", 0), result, 1.0, store))
    return store.root, model_path


@pytest.fixture(scope="module")
def lasa(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    store = lasa_like_store(root)
    out = root / "site"
    assert cli.main(["report", "--results", str(store), "-o", str(out), "-j", "1", "-q"]) == 0
    return store, out, (out / "index.html").read_text()


def links(page: str) -> list[str]:
    """Every href and src but in-page anchors and inline data (the empty favicon)."""
    return [html.unescape(x) for x in re.findall(r'(?:href|src)="([^"#][^"]*)"', page) if not x.startswith("data:")]


def table_body(page: str, tid: str) -> str:
    match = re.search(rf'<table class="[^"]*" id="{tid}">.*?<tbody>(.*?)</tbody>', page, re.S)
    assert match, f"no table {tid}"
    return match.group(1)


def test_the_page_ranks_as_the_leaderboard_and_lists_the_failed_job_with_its_reason(lasa):
    store, out, page = lasa
    df = ResultsStore(store).load()
    table, _ = leaderboard.summary(df, leaderboard.default_metrics(df))
    rows = re.findall(r'<span class="entry">([^<]+)</span>', table_body(page, "leaderboard-table"))
    assert [html.unescape(r) for r in rows] == list(table["entry"])
    assert rows[0].startswith("clf_gmr") and rows[-1] == "boom"  # boom: no ok job, listed last, unranked
    failures = table_body(page, "failures-table")
    assert "boom" in failures and "RuntimeError: diverged: the fit blew up at step 3" in html.unescape(failures)
    assert 'href="#failures">1</a>' in table_body(page, "leaderboard-table")  # the failed count links to them
    # the per-dataset heat grid: the toy dataset, a coloured cell per entry that ran on it
    grid = table_body(page, "per-dataset-dtw")
    assert grid.count("background:rgb(") == 2 and "toy" in grid


def test_the_tables_alone_are_one_sortable_page_for_leaderboard_html(lasa):
    from dsbench.report.page import tables_page

    store, _, _ = lasa
    text = tables_page(ResultsStore(store).load(), header_lines=["Made by `dsbench leaderboard` from **5** jobs."])
    assert 'class="sortable leaderboard"' in text and "<script>" in text and 'id="per-dataset-dtw"' in text
    assert "<code>dsbench leaderboard</code>" in text and "<strong>5</strong>" in text
    assert "**" not in text and "`" not in text.split("<script>")[0]  # no markdown shown literally
    assert not re.search(r'(?:href|src)="[a-z]+://', text)


def test_the_header_says_where_the_numbers_come_from(lasa):
    store, out, page = lasa
    head = html.unescape(page.split("</header>")[0])
    df = ResultsStore(store).load()
    assert f"dsbench report --results {store} -o {out}" in head
    assert f"dsbench {__version__}" in head and "clf_gmr" in head  # versions of the rows and of the plugins
    for value in (df["git"].iloc[0], df["machine"].iloc[0], df["protocol"].iloc[0], df["date"].iloc[0][:10]):
        assert value in head


def test_rows_of_code_that_has_since_changed_stay_out_and_the_header_says_so(lasa, tmp_path, capsys):
    store, _, _ = lasa
    copy = tmp_path / "results"
    shutil.copytree(store, copy)
    df = ResultsStore(copy).load()
    linear = df[df["learner"] == "linear"].iloc[0].to_dict()
    values = json.loads(linear["values"])
    values["dtw"] = [98765.4] * len(values["dtw"])
    stale = {**linear, "key": "stale-linear", "code": json.dumps({"dsbench": "0123456789abcdef"}), "dtw": 98765.4,
             "values": json.dumps(values), "date": "2099-01-01T00:00:00+00:00"}  # newer: it would supersede the row
    ResultsStore(copy).write_row(stale)
    out = tmp_path / "site"
    assert run(capsys, "report", "--results", copy, "-o", out, "-j", "1", "-q", "--no-fields").returncode == 0
    page = html.unescape((out / "index.html").read_text())
    head = page.split("</header>")[0]
    assert "cache check" in head and "Left out 1 stale row of" in head and "(linear 1)" in head
    assert "boom 1: learner not installed" in head.replace("(", "")  # boom's plugin is gone: shown, not checked
    board = table_body(page, "leaderboard-table")
    assert leaderboard.fmt(linear["dtw"]) in board and "98765" not in board


def test_every_link_resolves_offline_and_every_picture_decodes(lasa):
    store, out, page = lasa
    found = links(page)
    assert not [u for u in found if re.match(r"[a-z]+://", u)], "the page must not fetch anything"
    assert "<script src" not in page and "<link rel=\"stylesheet\"" not in page  # style and script inline
    ids = re.findall(r' id="([^"]+)"', page)
    assert len(ids) == len(set(ids)), "ids must be unique (the script finds tables by id)"
    models = [u for u in found if u.endswith(".npz")]
    jobs = [u for u in found if u.startswith("jobs/")]
    pictures = [u for u in found if u.endswith(".png")]
    assert len(models) >= 2 and len(pictures) == 2 * 2  # the ok jobs' models; a thumbnail + full size per field
    for u in found:
        assert (out / u).resolve().is_file(), u
    for u in models:
        meta, _ = read_model_file(out / u)
        assert meta["learner"] in ("linear", "clf_gmr")
    job = json.loads((out / jobs[0]).read_text())
    assert {"params_full", "versions", "git", "machine", "status"} <= set(job)
    for u in pictures:
        image = Image.open(out / u)
        image.load()
        assert np.asarray(image.convert("L")).std() > 10, f"{u} is blank"


def test_the_field_of_a_certified_learner_has_level_sets_and_a_rebuild_reuses_the_pictures(lasa, tmp_path, monkeypatch,
                                                                                           capsys):
    store, out, page = lasa
    meta = {p.name: json.loads(p.read_text()) for p in (out / "img").glob("*.json")}
    level_sets = {name.split("-")[1]: m["extra"]["level_sets"] for name, m in meta.items()}
    assert level_sets == {"clf_gmr": True, "linear": True}  # both are certified (V = xᵀPx for linear)
    before = {p.name: p.read_bytes() for p in (out / "img").glob("*.png")}

    def no_drawing(*a, **k):
        raise AssertionError("an unchanged picture was drawn again")

    monkeypatch.setattr(assets, "draw_field_asset", no_drawing)
    res = run(capsys, "report", "--results", store, "-o", out, "-j", "1", "-q")
    assert res.returncode == 0 and "2 pictures (2 reused from the previous build)" in res.stdout
    assert {p.name: p.read_bytes() for p in (out / "img").glob("*.png")} == before
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")], "a temporary folder was left behind"


def test_bad_input_is_one_line_and_leaves_nothing_behind(lasa, tmp_path, capsys):
    store, _, _ = lasa
    one_error_line(run(capsys, "report", "--results", tmp_path / "nowhere", "-o", tmp_path / "r"),
                   f"--results {tmp_path / 'nowhere'} does not exist")
    (tmp_path / "empty" / "rows").mkdir(parents=True)
    one_error_line(run(capsys, "report", "--results", tmp_path / "empty", "-o", tmp_path / "r"), "no results in")
    afile = tmp_path / "page.html"
    afile.write_text("mine")
    one_error_line(run(capsys, "report", "--results", store, "-o", afile), f"-o {afile} is a file")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    one_error_line(run(capsys, "report", "--results", store, "-o", tmp_path / "mine"), "not a dsbench report")
    assert afile.read_text() == "mine" and (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "mine", "page.html"]


def test_a_ur5e_store_shows_the_outcome_table_and_the_tcp_paths(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(assets, "SIM_TIME_LIMIT", 0.2)  # re-run 0.2 s of each run, not up to 15 s
    runs = [{"start": 0, "condition": "clean", "success": True, "outcome": "success", "reason": "stopped"},
            {"start": 3, "condition": "perturbed", "success": False, "outcome": "collision",
             "reason": "contact: protective stop"}]
    store, model = ur5e_store(tmp_path, runs)
    out = tmp_path / "site"
    res = run(capsys, "report", "--results", store, "-o", out, "-j", "1", "-q")
    assert res.returncode == 0, res.stderr
    page = (out / "index.html").read_text()
    assert 'task_success <span class="unit">fraction</span>' in page  # a task store's metrics head the leaderboard
    outcomes = html.unescape(table_body(page, "outcomes-table"))
    clean, perturbed = outcomes.split("</tr>")[:2]
    assert "clean" in clean and re.search(r'data-v="1\.0"[^>]*>1</td>', clean)  # 1 success
    assert "perturbed" in perturbed and "collision: contact: protective stop ×1" in perturbed
    paths = [u for u in links(page) if u.startswith("img/paths-") and u.endswith(".png")]
    assert len(paths) == 2 and all(Image.open(out / u).size[0] > 500 for u in paths)
    assert "2 of 2 re-simulated runs ended otherwise than the row records" in page  # 0.2 s: neither finished
    # the 3-D model's field: the x-y, x-z and y-z planes through the goal, side by side
    field = next(u for u in links(page) if u.startswith("img/field-") and u.endswith(".thumb.png"))
    width, height = Image.open(out / field).size
    assert width > 2 * height


def test_plot_draws_a_certified_model_from_a_store_with_level_sets(lasa, tmp_path, capsys):
    store, _, _ = lasa
    row = ResultsStore(store).load().query("learner == 'clf_gmr'").iloc[0]
    target = tmp_path / "clf.png"
    res = run(capsys, "plot", "-m", store / row["model"], "-o", target, "--json")  # the store names the dataset
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["learner"] == "clf_gmr" and info["certified"] and info["level_sets"] and info["reproductions"] == 3
    assert info["dataset"].endswith("toy")
    image = np.asarray(Image.open(target).convert("L"))
    assert image.shape[0] > 500 and image.std() > 10


def test_plot_start_draws_one_rollout_into_an_svg(lasa, tmp_path, capsys):
    store, _, _ = lasa
    row = ResultsStore(store).load().query("learner == 'linear'").iloc[0]
    res = run(capsys, "plot", "-m", store / row["model"], "-o", tmp_path / "lin.svg", "--start", "-30,-20", "--grid", "20",
              "--json")
    assert res.returncode == 0, res.stderr
    rollout = json.loads(res.stdout)["rollout"]
    assert rollout["start"] == [-30.0, -20.0] and rollout["end_distance"] < 1.0  # a stable linear field: home
    assert (tmp_path / "lin.svg").read_text().startswith("<?xml")


def test_plot_bad_input_is_one_line_and_writes_nothing(lasa, tmp_path, capsys):
    store, _, _ = lasa
    model = store / ResultsStore(store).load().query("learner == 'linear'").iloc[0]["model"]
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a model")
    one_error_line(run(capsys, "plot", "-m", junk, "-d", "lasa/GShape", "-o", tmp_path / "a.png"), f"model file {junk}")
    one_error_line(run(capsys, "plot", "-m", tmp_path / "none.npz", "-o", tmp_path / "a.png"), "does not exist")
    one_error_line(run(capsys, "plot", "-m", model, "-o", tmp_path), f"-o {tmp_path} is a folder")
    one_error_line(run(capsys, "plot", "-m", model, "-o", tmp_path / "a.gif"), "unknown picture format")
    one_error_line(run(capsys, "plot", "-m", model, "-o", tmp_path / "a.png", "--start", "1,2,3"), "has 3 finite values")
    one_error_line(run(capsys, "plot", "-m", model, "-d", "ur5e/grasp", "-o", tmp_path / "a.png"), "has dimension 2")
    stray = tmp_path / "stray.npz"
    stray.write_bytes(model.read_bytes())  # outside a store: nothing names its dataset
    one_error_line(run(capsys, "plot", "-m", stray, "-o", tmp_path / "a.png"), "pass -d DATASET")
    assert not (tmp_path / "a.png").exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]

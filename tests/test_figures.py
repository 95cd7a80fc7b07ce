"""Each figure from a tiny results set: a non-empty image with the expected series; clear failures;
the missing jobs of all figures asked for run in one batch, on -j workers."""

import numpy as np
import pandas as pd
import pytest

from dsbench.errors import DsbenchError
from dsbench.executors.inline import InlineExecutor
from dsbench.figures import FIGURES
from dsbench.figures.context import FigureContext, Need, needs
from dsbench.figures.lasa import COMPARED
from dsbench.figures.render import make_figures
from dsbench.results import ResultsStore
from dsbench.runner import _row, make_jobs

pytest.importorskip("dsbench_il2s")

# two epochs reproduce poorly, so il2s would fit each model twice (its warp fallback): not what these tests are about
TINY = {"il2s": {"epochs": 2, "subsample": 25, "candidates": 1, "checkpoints": 1, "warp_fallback": 0}}


def counts(fig):
    return [len(getattr(ax, "dsbench_series", [])) for ax in fig.axes if getattr(ax, "dsbench_series", None)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return tmp_path_factory.mktemp("figres")


def ctx_for(store, **kw):
    return FigureContext(store, overrides=TINY, executor=InlineExecutor, **kw)


def assert_read_what_it_declares(ctx, name):
    """Drawing read exactly the jobs the figure's @needs declares, so the batch before drawing ran them all."""
    declared = {(str(store.root), job.key) for need in FIGURES[name].needs(ctx) for store, jobs in [ctx.jobs(*need)]
                for job in jobs}
    assert set(ctx.asked) == declared


def test_every_figure_declares_its_needs():
    assert [name for name, fig in FIGURES.items() if not callable(getattr(fig, "needs", None))] == []


@pytest.mark.parametrize("name,expected", [
    ("fig4", [1, 3]),
    ("fig5", [2, 2, 2]),
    ("fig7", [3, 3, 1, 1]),
    ("fig9", [4, 4]),
])
def test_model_figures(store, tmp_path, name, expected):
    ctx = ctx_for(store, figure=name)
    fig = FIGURES[name](ctx)
    assert counts(fig) == expected
    assert_read_what_it_declares(ctx, name)
    paths = make_figures([name], out=tmp_path, results=store, overrides=TINY, executor=InlineExecutor)
    assert [p.suffix for p in paths] == [".png", ".pdf"] and all(p.stat().st_size > 5000 for p in paths)


def test_the_ablations_fit_the_papers_method_without_the_warp_fallback(store):
    # an ablation changes one part of the method: il2s's fallback would fit a warped model in place of a variant
    # that reproduces poorly (PShape at 10 α) and hide what the figure shows; the default-model figures keep it
    ctx = ctx_for(store)
    for name in ("fig7", "fig9"):
        params = [need.params for need in FIGURES[name].needs(ctx)]
        assert len(params) in (2, 6) and all(p.get("warp_fallback") == 0 for p in params), name
    assert all("warp_fallback" not in (need.params or {}) for need in FIGURES["fig6"].needs(ctx))


def test_fig6_has_the_six_shapes(store):
    ctx = ctx_for(store, figure="fig6")
    fig = FIGURES["fig6"](ctx)
    assert counts(fig) == [2] * 6
    assert_read_what_it_declares(ctx, "fig6")
    assert [ax.get_title() for ax in fig.axes] == ["Angle", "CShape", "GShape", "PShape", "Sshape", "Worm"]


def fake_results(store, learners):
    """Rows as the runner writes them, with made-up metric values (the tiny results set)."""
    rng = np.random.default_rng(0)
    s = ResultsStore(store)
    for learner in learners:
        for job in make_jobs([learner], ["lasa/six"], [0]):
            metrics = {m: {"mean": float(v.mean()), "std": float(v.std()), "values": v.tolist(), "unit": u}
                       for m, v, u in (("rmse", rng.uniform(1, 9, 7), "mm"), ("dtw", rng.uniform(20, 90, 7), "mm"),
                                       ("fit_s", rng.uniform(1, 60, 1), "s"), ("infer_us", rng.uniform(5, 30, 1), "us"),
                                       ("throughput", rng.uniform(1e5, 1e6, 1), "states/s"))}
            s.write_row(_row(job, {"status": "ok", "metrics": metrics}, 1.0, s))


def test_fig8_and_table1_from_results(tmp_path):
    from dsbench import registry

    installed = [l for l in COMPARED if l in registry.learners()]
    fake_results(tmp_path / "res", [*installed, "linear"])
    ctx = FigureContext(tmp_path / "res", train=False, figure="fig8")
    fig = FIGURES["fig8"](ctx)
    assert counts(fig) == [len(installed), len(installed)]
    assert_read_what_it_declares(ctx, "fig8")
    ctx = FigureContext(tmp_path / "res", train=False)
    table = FIGURES["table1"](ctx)
    assert_read_what_it_declares(ctx, "table1")
    assert list(table["learner"]) == [*installed, "linear"]
    assert (table["fit_s_mean"] > 0).all() and table["machine"].str.contains("cores").all()
    paths = make_figures(["table1"], out=tmp_path / "out", results=tmp_path / "res", train=False)
    assert "| learner |" in paths[0].read_text()


def test_missing_inputs_fail_clearly(tmp_path, monkeypatch):
    with pytest.raises(DsbenchError, match="missing from"):
        FIGURES["fig4"](FigureContext(tmp_path / "empty", train=False, figure="fig4"))
    from dsbench import plugins

    monkeypatch.setenv("DSBENCH_BLOCK_PLUGINS", "il2s")
    plugins.reset()
    with pytest.raises(DsbenchError, match="needs learner 'il2s', which is not installed"):
        FIGURES["fig6"](FigureContext(tmp_path / "empty", figure="fig6"))


def test_cli_unknown_figure(cli):
    res = cli("figures", "--only", "fig99")
    assert res.returncode == 2 and "unknown figure 'fig99'" in res.stderr


@pytest.fixture(scope="module")
def ur5e_store(tmp_path_factory):
    """A tiny UR5e results set: linear models of both tasks, as rows the runner would write."""
    from dsbench.baseline import LinearDS
    from dsbench.runner import load_dataset

    root = tmp_path_factory.mktemp("ur5e_res")
    store = ResultsStore(root)
    for dataset in ("ur5e/grasp", "ur5e/docking"):
        (job,) = make_jobs(["linear"], [dataset], [0])
        path = LinearDS().fit(load_dataset(dataset)).save(root / "tmp.npz")
        store.write_row(_row(job, {"status": "ok", "metrics": {}, "model_bytes": path.read_bytes()}, 0.1, store))
    return root


@pytest.mark.parametrize("name,expected", [("fig11", [2, 1]), ("fig13", [1, 1]), ("fig14", [6, 2]), ("fig15", [2, 2])])
def test_ur5e_figures(ur5e_store, tmp_path, name, expected):
    ctx = FigureContext(ur5e_store, ur5e_results=ur5e_store, robot_learner="linear", train=False, figure=name,
                        ur5e_starts=(0,), time_limit=2.0, noise_levels=(0.0, 0.002))
    fig = FIGURES[name](ctx)
    assert counts(fig) == expected
    assert_read_what_it_declares(ctx, name)
    from dsbench.figures.render import save_figure

    paths = save_figure(fig, tmp_path, name)
    assert all(p.stat().st_size > 5000 for p in paths)


def test_ur5e_figures_need_their_models(tmp_path):
    ctx = FigureContext(tmp_path / "none", ur5e_results=tmp_path / "none", robot_learner="linear", train=False, figure="fig14")
    with pytest.raises(DsbenchError, match="fig14 needs 1 results missing"):
        FIGURES["fig14"](ctx)


class RecordingExecutor(InlineExecutor):
    """Runs jobs in this process, with the capacity of the worker count it was made for, and keeps them."""

    def __init__(self, workers):
        super().__init__()
        self.capacity, self.submitted = workers, []

    def submit(self, job, timeout):
        self.submitted.append(job)
        super().submit(job, timeout)


def test_cli_runs_the_missing_jobs_of_all_figures_in_one_batch(tmp_path, monkeypatch, toy_dataset, capsys):
    from dsbench.cli import main
    from dsbench.runner import make_jobs

    toy = str(toy_dataset)

    def table(seeds):
        @needs(lambda ctx: [Need("linear", [toy], seeds=seeds)])
        def figure(ctx):
            """dtw of linear on the toy demos"""
            return pd.DataFrame({"seed": list(seeds), "dtw": list(ctx.rows("linear", [toy], seeds=seeds)["dtw"])})
        return figure

    monkeypatch.setitem(FIGURES, "one", table((0, 1)))
    monkeypatch.setitem(FIGURES, "two", table((1, 2)))  # seed 1 is in both: run once
    made = []

    def make_executor(name, *, workers=None, **kw):
        made.append((name, workers, RecordingExecutor(workers)))
        return made[-1][2]

    monkeypatch.setattr("dsbench.figures.context.make_executor", make_executor)
    args = ["figures", "--only", "one", "two", "-j", "2", "--results", tmp_path / "res", "--out", tmp_path / "out",
            "-q"]
    assert main(list(map(str, args))) == 0
    (name, workers, executor), = made  # one executor for both figures, with the worker count asked for
    assert (name, workers) == ("local", 2)
    assert [j.key for j in executor.submitted] == [j.key for j in make_jobs(["linear"], [toy], [0, 1, 2])]
    written = [str(tmp_path / "out" / f) for f in ("one.md", "one.csv", "two.md", "two.csv")]
    assert capsys.readouterr().out.split() == written  # each figure's files as it is made
    rows = sorted((tmp_path / "res" / "rows").glob("*.parquet"))
    assert len(rows) == 3 and all(pd.read_parquet(r)["status"].iloc[0] == "ok" for r in rows)
    stamps = [r.stat().st_mtime_ns for r in rows]

    assert main(list(map(str, args))) == 0
    assert len(made) == 1 and [r.stat().st_mtime_ns for r in rows] == stamps  # cached: nothing ran, no row rewritten
    assert (tmp_path / "out" / "two.csv").read_text().splitlines()[0] == "seed,dtw"

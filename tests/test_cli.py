"""The command line as a user meets it: one clear error line and status 2 for bad input."""

import json

import numpy as np
import pytest

import dsbench


def one_error_line(res, *needles):
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_unknown_learner_and_dataset(cli, tmp_path, toy_dataset):
    results = tmp_path / "res"
    one_error_line(cli("run", "-l", "linearr", "-d", toy_dataset, "--results", results), "unknown learner 'linearr'", "linear")
    one_error_line(cli("run", "-l", "linear", "-d", "lasa/NoSuchShape", "--results", results), "unknown dataset 'lasa/NoSuchShape'")
    one_error_line(cli("run", "-l", "linear", "-d", toy_dataset, "-p", "linear.nope=1", "--results", results), "no parameter nope")
    assert not (results / "rows").exists() or not list((results / "rows").iterdir())


def test_fit_evaluate_round_trip_and_corrupted_model(cli, tmp_path, toy_dataset):
    model = tmp_path / "m" / "linear.npz"
    res = cli("fit", "-l", "linear", "-d", toy_dataset, "-o", model)
    assert res.returncode == 0, res.stderr
    assert model.is_file()
    res = cli("evaluate", "-m", model, "-d", toy_dataset, "--metric", "rmse", "--metric", "final", "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["learner"] == "linear"
    assert set(report["results"][str(toy_dataset)]) == {"rmse", "final"}

    # in-process, the same model gives the same figures
    from dsbench.evaluation import EVALUATORS, Evaluation
    from dsbench.learner import load_model
    from dsbench.loaders import load_path

    demos = load_path(toy_dataset)
    expect = Evaluation(load_model(model), demos).run({"rmse": EVALUATORS["rmse"]})["rmse"]["mean"]
    assert report["results"][str(toy_dataset)]["rmse"]["mean"] == pytest.approx(expect, rel=1e-12)

    bad = tmp_path / "bad.npz"
    bad.write_bytes(model.read_bytes()[:200])  # truncated
    one_error_line(cli("evaluate", "-m", bad, "-d", toy_dataset), "bad.npz", "corrupted")
    junk = tmp_path / "junk.npz"
    np.savez(junk, weights=np.zeros(3))
    one_error_line(cli("evaluate", "-m", junk, "-d", toy_dataset), "junk.npz", "no dsbench header")
    one_error_line(cli("evaluate", "-m", tmp_path / "missing.npz", "-d", toy_dataset), "does not exist")


def test_fit_failure_leaves_no_partial_model(cli, tmp_path):
    out = tmp_path / "never.npz"
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x0\n0,1\n0,0\n")
    one_error_line(cli("fit", "-l", "linear", "-d", bad, "-o", out), "bad.csv", "not strictly increasing")
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_model_files_never_unpickle(tmp_path):
    """An object array in a model file is refused rather than unpickled."""
    import pickle

    from dsbench.errors import ModelFileError
    from dsbench.learner import read_model_file

    path = tmp_path / "evil.npz"
    np.savez(path, __dsbench_meta__=np.array([pickle.dumps(print)], dtype=object))
    with pytest.raises(ModelFileError):
        read_model_file(path)


def test_bench_json_reports_the_baseline(cli, toy_dataset):
    res = cli("bench", "-l", "linear", "-d", toy_dataset, "--json", "--calls", "1000")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    (row,) = report["learners"]
    assert row["learner"] == "linear" and row["infer_calls"] == 1000
    assert row["fit_s"] > 0 and row["infer_us"] > 0 and row["throughput"] > 0
    assert "cores" in report["machine"]


def test_bench_pays_a_learners_warm_up_before_it_times_the_fit(toy_dataset, monkeypatch):
    import time

    from dsbench.baseline import LinearDS
    from dsbench.bench import bench

    calls = []

    def warm_up(cls):  # a learner's one-off per-process cost, such as IL2S's torch imports
        calls.append(cls)
        time.sleep(0.5)

    monkeypatch.setattr(LinearDS, "warm_up", classmethod(warm_up), raising=False)
    monkeypatch.setattr("dsbench.executors.warm._warm", set())  # warm-ups are once per process: none paid yet
    (row,) = bench(["linear"], str(toy_dataset), calls=1000)["learners"]
    assert calls == [LinearDS] and 0 < row["fit_s"] < 0.5


def test_plugins_command_lists_builtins(cli):
    res = cli("plugins")
    assert res.returncode == 0
    assert f"dsbench.builtin.learners {dsbench.__version__} (built-in" in res.stdout and "learners: linear" in res.stdout


def test_run_on_bad_data_stops_before_any_job(cli, tmp_path):
    bad = tmp_path / "demos"
    bad.mkdir()
    (bad / "d.csv").write_text("t,x0,x1\n0,1,1\n0.1,0.5\n0.2,0,0\n")  # a short row: a missing value
    results = tmp_path / "res"
    one_error_line(cli("run", "-l", "linear", "-d", bad, "--results", results), "d.csv", "non-finite", "sample 1")
    assert not (results / "rows").exists() or not list((results / "rows").iterdir())

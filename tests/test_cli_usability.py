"""What a user of the command line expects: negative comma lists, bad options refused before any job,
honest exit statuses, valid JSON, quiet broken pipes, --version, help everywhere, progress in logs."""

import argparse
import io
import json
import subprocess
import sys

import pytest

import dsbench
from dsbench.cli import build_parser, main

from throwaway import make_package
from test_cli import one_error_line


def in_process(capsys, *args):
    """``dsbench ARGS`` in this process, as a CompletedProcess-like result."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


@pytest.fixture
def throwaway_env(tmp_path):
    return {"PYTHONPATH": str(make_package(tmp_path / "site"))}


# -- 1. comma lists led by a negative number ----------------------------------------------------
def test_comma_lists_starting_with_a_negative_number_are_values():
    parser = build_parser()
    args = parser.parse_args(["sim", "-m", "m.npz", "--task", "ur5e/grasp", "--start", "-0.05,0.1,0.1"])
    assert args.start == "-0.05,0.1,0.1"
    args = parser.parse_args(["run", "-d", "lasa/GShape", "-g", "linear.margin=1,2", "-s", "3"])
    assert args.grid == ["linear.margin=1,2"] and args.seed == [3]  # options still are options
    pytest.importorskip("dsbench_ur_rtde")
    args = parser.parse_args(["hardware", "run", "--robot-ip", "10.0.0.1", "--workspace", "-0.8,-0.2,-0.45,0.2,0.05,0.6",
                              "--goal-offset", "-1e-3,0,0,0,0,3.1416", "--dry-run"])
    assert args.workspace == "-0.8,-0.2,-0.45,0.2,0.05,0.6" and args.goal_offset == "-1e-3,0,0,0,0,3.1416"


def test_usage_errors_are_one_line(capsys):
    one_error_line(in_process(capsys, "run", "--no-such-option"), "unrecognized arguments: --no-such-option", "--help")


# -- 2. --results that cannot hold results --------------------------------------------------------
def test_results_that_is_a_file_or_below_one_is_refused_before_any_job(capsys, tmp_path, toy_dataset):
    afile = tmp_path / "results.txt"
    afile.write_text("mine")
    one_error_line(in_process(capsys, "run", "-l", "linear", "-d", toy_dataset, "--results", afile),
                   f"--results {afile} is a file")
    one_error_line(in_process(capsys, "run", "-l", "linear", "-d", toy_dataset, "--results", afile / "sub"),
                   "cannot write results there")
    assert afile.read_text() == "mine"


# -- 3. bad parameters, seeds, timeouts and grids --------------------------------------------------
@pytest.mark.parametrize("flags,needle", [
    (["-p", "linear.margin=abc"], "parameter margin must be a number like its default 0.001, got 'abc'"),
    (["-p", "linear.max_iter=1.5"], "parameter max_iter must be an integer"),
    (["-g", "linear.max_iter=10,x"], "parameter max_iter must be an integer"),
    (["-g", "linear.margin="], "give one or more values"),
    (["-s", "-1"], "'-1' is not an integer >= 0"),
    (["--timeout", "0"], "argument --timeout: '0' is not a number > 0"),
    (["-j", "0"], "argument -j/--jobs: '0' is not an integer >= 1"),
])
def test_bad_run_options_stop_before_any_job(capsys, tmp_path, toy_dataset, flags, needle):
    results = tmp_path / "res"
    one_error_line(in_process(capsys, "run", "-l", "linear", "-d", toy_dataset, "--results", results, *flags), needle)
    assert not results.exists()


def test_a_learners_own_check_runs_in_the_driver(capsys, tmp_path, toy_dataset):
    pytest.importorskip("dsbench_seds")
    one_error_line(in_process(capsys, "run", "-l", "seds", "-d", toy_dataset, "-p", "seds.n_components=abc",
                              "--results", tmp_path / "r"), "learner 'seds'", "n_components must be an integer")
    one_error_line(in_process(capsys, "run", "-l", "seds", "-d", toy_dataset, "-p", 'seds.objective="nope"',
                              "--results", tmp_path / "r"), "objective must be one of")
    assert not (tmp_path / "r").exists()


def test_run_file_seeds_are_checked(capsys, tmp_path, toy_dataset):
    run = tmp_path / "sweep.toml"
    run.write_text(f'datasets = ["{toy_dataset}"]\nseeds = [-2]\n[learners.linear]\n')
    one_error_line(in_process(capsys, "run", "-c", run, "--results", tmp_path / "r"), "seed -2 is not an integer >= 0")


def test_fit_refuses_bad_values_in_one_line(cli, tmp_path, toy_dataset):
    out = tmp_path / "m.npz"
    one_error_line(cli("fit", "-l", "linear", "-d", toy_dataset, "-p", "margin=abc", "-o", out), "margin must be a number")
    one_error_line(cli("fit", "-l", "linear", "-d", toy_dataset, "-s", "-1", "-o", out), "is not an integer >= 0")
    assert not out.exists()


# -- 4. the exit status of a run with failed jobs -----------------------------------------------------
def test_run_with_a_failed_job_exits_1_and_says_how_many(cli, tmp_path, toy_dataset, throwaway_env):
    res = cli("run", "-l", "decay", "-l", "boom", "-d", toy_dataset, "-s", "0", "--results", tmp_path / "r", "-q",
              "--json", env=throwaway_env)
    assert res.returncode == 1, res.stderr
    summary = json.loads(res.stdout)
    assert (summary["ok"], summary["failed"], summary["failed_total"], summary["total"]) == (1, 1, 1, 2)
    # run again: the stored failure is not rerun, and still fails the run
    res = cli("run", "-l", "decay", "-l", "boom", "-d", toy_dataset, "-s", "0", "--results", tmp_path / "r", "-q",
              env=throwaway_env)
    assert res.returncode == 1
    assert res.stdout.strip().splitlines()[-1].endswith(
        "FAILED: 1 of 2 jobs, 1 of them from earlier runs (their rows' error column says why; --retry-failed reruns them)")
    res = cli("run", "-l", "decay", "-d", toy_dataset, "-s", "0", "--results", tmp_path / "r", "-q", env=throwaway_env)
    assert res.returncode == 0 and "FAILED" not in res.stdout


# -- 5. JSON and pipes -------------------------------------------------------------------------------
def test_evaluate_json_writes_null_for_nan(cli, tmp_path):
    model = tmp_path / "grasp.npz"
    assert cli("fit", "-q", "-l", "linear", "-d", "ur5e/grasp", "-o", model).returncode == 0
    res = cli("evaluate", "-q", "-m", model, "-d", "ur5e/grasp", "--metric", "sea", "--metric", "rmse", "--json")
    assert res.returncode == 0, res.stderr
    assert "NaN" not in res.stdout
    report = json.loads(res.stdout, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    assert report["results"]["ur5e/grasp"]["sea"]["mean"] is None  # the swept area is 2-D only
    assert report["results"]["ur5e/grasp"]["rmse"]["mean"] > 0


def test_a_closed_pipe_ends_quietly():
    proc = subprocess.Popen([sys.executable, "-m", "dsbench", "plugins", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # like `| head` that has read enough
    err = proc.stderr.read().decode()
    assert proc.wait(120) == 141 and err == ""


# -- 6. what a user looks for ---------------------------------------------------------------------------
def test_version_and_python_m_dsbench():
    res = subprocess.run([sys.executable, "-m", "dsbench", "--version"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == f"dsbench {dsbench.__version__}"


def _parsers(parser, prog="dsbench"):
    yield prog, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{prog} {name}")


def test_every_option_of_every_command_has_help():
    missing = []
    for prog, parser in _parsers(build_parser()):
        for action in parser._actions:
            if not action.help:
                missing.append(f"{prog} {'/'.join(action.option_strings) or action.dest}")
            if isinstance(action, argparse._SubParsersAction):
                missing += [f"{prog} {c.dest}" for c in action._choices_actions if not c.help]
    assert not missing, missing
    progs = {prog for prog, _ in _parsers(build_parser())}
    assert {"dsbench record", "dsbench sim", "dsbench run", "dsbench learners"} <= progs


def test_learners_params_lists_every_hyperparameter_with_default_and_description(capsys):
    res = in_process(capsys, "learners", "--params", "--json")
    assert res.returncode == 0, res.stderr
    learners = {item["name"]: item for item in json.loads(res.stdout)}
    assert "linear" in learners
    from dsbench import registry

    for name, item in learners.items():
        cls = registry.learners().get(name)
        assert [p["name"] for p in item["params"]] == cls._param_names()
        undocumented = [p["name"] for p in item["params"] if not p["doc"]]
        assert not undocumented, f"{name}: no description for {undocumented}"
    assert {p["name"]: p["default"] for p in learners["linear"]["params"]} == {"margin": 0.001, "max_iter": 500}
    text = in_process(capsys, "learners", "--params").stdout
    assert "    margin=0.001  m in A + Aᵀ" in text


def test_listings_and_validate_speak_json(capsys, toy_dataset):
    datasets = {d["name"]: d for d in json.loads(in_process(capsys, "datasets", "--json").stdout)}
    assert len(datasets["lasa/six"]["members"]) == 6 and "members" not in datasets["lasa/GShape"]
    evaluators = [e["name"] for e in json.loads(in_process(capsys, "evaluators", "--json").stdout)]
    assert {"dtw", "rmse", "final"} <= set(evaluators)
    report = json.loads(in_process(capsys, "validate", toy_dataset, "--json").stdout)
    assert report["valid"] is True and report["demos"] == 3 and report["dim"] == 2
    assert report["samples"] == {"min": 120, "max": 120}


def test_sim_json_holds_only_json(cli, tmp_path):
    model = tmp_path / "grasp.npz"
    assert cli("fit", "-q", "-l", "linear", "-d", "ur5e/grasp", "-o", model).returncode == 0
    res = cli("sim", "-m", model, "--task", "ur5e/grasp", "--start", "0", "--time-limit", "0.2", "--json")
    assert res.returncode in (0, 1), res.stderr
    report = json.loads(res.stdout)
    (run,) = report["results"]
    assert report["runs"] == 1 and run["start"] == 0 and "trace" not in run and run["outcome"]


# -- 7. progress in logs ---------------------------------------------------------------------------------
def test_ticker_writes_plain_lines_when_not_a_tty(monkeypatch):
    import time

    from dsbench import progress

    monkeypatch.setattr(progress, "EVERY", 0.05)
    stream = io.StringIO()
    with progress.Ticker("fitting il2s on lasa/GShape", stream=stream):
        time.sleep(0.3)
    lines = stream.getvalue().splitlines()
    assert len(lines) >= 2 and all(line.startswith("fitting il2s on lasa/GShape ... ") for line in lines)
    assert "\r" not in stream.getvalue()
    quiet = io.StringIO()
    with progress.Ticker("x", stream=quiet, enabled=False):
        time.sleep(0.1)
    assert quiet.getvalue() == ""


def test_fit_and_run_show_progress_in_a_log_and_q_silences_it(cli, tmp_path, toy_dataset, throwaway_env):
    env = {**throwaway_env, "DSBENCH_PROGRESS_EVERY": "0.2", "THROWAWAY_SLOW_FIT": "1"}
    res = cli("fit", "-l", "decay", "-d", toy_dataset, "-o", tmp_path / "m.npz", env=env)
    assert res.returncode == 0, res.stderr
    assert any(line.startswith("fitting decay on ") and line.endswith(" s") for line in res.stderr.splitlines())
    quiet = cli("fit", "-q", "-l", "decay", "-d", toy_dataset, "-o", tmp_path / "m.npz", env=env)
    assert "fitting" not in quiet.stderr
    res = cli("run", "-l", "decay", "-d", toy_dataset, "-s", "0", "--results", tmp_path / "r", env=env)
    assert res.returncode == 0, res.stderr
    assert "0/1 jobs done ... " in res.stderr


def test_a_parameter_with_choices_takes_any_of_them_through_dash_p_and_refuses_the_rest(capsys, tmp_path,
                                                                                        toy_dataset, monkeypatch):
    from dsbench.baseline import LinearDS
    from dsbench.learner import is_choice

    # a choice set mixing a string and bools, as IL2S's compile, checked instead of the default's type (here an
    # integer's): 1 is refused although 1 == True in Python
    monkeypatch.setattr(LinearDS, "param_choices", {"max_iter": ("auto", True, False)}, raising=False)
    assert is_choice(True, ("auto", True)) and not is_choice(1, ("auto", True)) and not is_choice(True, (1, "a"))
    one_error_line(in_process(capsys, "run", "-l", "linear", "-d", toy_dataset, "-p", "linear.max_iter=1",
                              "--results", tmp_path / "r"), 'parameter max_iter must be one of "auto", true, false, got 1')
    assert not (tmp_path / "r").exists()

"""`dsbench run`: failed rows, timeouts, caching, and resume after SIGKILL with nothing lost or doubled."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import dsbench
from dsbench.results import ResultsStore

from throwaway import make_package

DETERMINISTIC = ["learner", "dataset", "seed", "status", "rmse", "dtw", "frechet", "final", "convergence", "key"]


@pytest.fixture
def env(tmp_path):
    root = make_package(tmp_path / "site")
    return {"PYTHONPATH": str(root)}


def rows(results):
    return ResultsStore(results).load().sort_values("key").reset_index(drop=True)


def test_third_party_learner_is_scored_and_failures_become_rows(cli, env, tmp_path, toy_dataset):
    results = tmp_path / "res"
    res = cli("run", "-l", "decay", "-l", "sleepy", "-l", "boom", "-d", toy_dataset, "-s", "0", "--results", results,
              "--timeout", "10", "-q", env=env)
    assert res.returncode == 1, res.stderr  # a failed job fails the run; the last line says how many
    assert "3 jobs: 1 ok, 2 failed" in res.stdout and res.stdout.strip().splitlines()[-1].endswith(
        "FAILED: 2 of 3 jobs (their rows' error column says why; --retry-failed reruns them)")
    df = rows(results).set_index("learner")
    assert df.loc["decay", "status"] == "ok" and df.loc["decay", "convergence"] == 1.0
    assert df.loc["decay", "dtw"] > 0 and np.isfinite(df.loc["decay", "rmse"])
    assert df.loc["boom", "status"] == "failed" and "boom goes the learner" in df.loc["boom", "error"]
    assert df.loc["sleepy", "status"] == "failed" and "timeout" in df.loc["sleepy", "error"]
    assert df.loc["decay", "versions"] == json.dumps({"dsbench": dsbench.__version__, "throwaway": "0.3.1"})
    for col in ("git", "machine", "date", "params", "seed", "model"):
        assert col in df.columns
    # the model file the row points to is content-hashed and loads
    model = results / df.loc["decay", "model"]
    assert model.is_file() and len(model.stem) == 64
    # finished jobs are never rerun; failed ones only when asked
    again = cli("run", "-l", "decay", "-l", "boom", "-d", toy_dataset, "-s", "0", "--results", results, "-q", env=env)
    assert "0 ok, 0 failed, 2 already done" in again.stdout
    retry = cli("run", "-l", "boom", "-d", toy_dataset, "-s", "0", "--results", results, "-q", "--retry-failed", env=env)
    assert "0 ok, 1 failed, 0 already done" in retry.stdout
    assert len(rows(results)) == 3


def test_sigkill_midway_then_resume_gives_the_rows_of_an_uninterrupted_run(env, tmp_path, toy_dataset):
    args = ["-l", "decay", "-d", toy_dataset, "-s", "0", "-s", "1", "-s", "2", "-s", "3", "-q"]
    slow = {**os.environ, **env, "THROWAWAY_SLOW_FIT": "1.5"}
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "dsbench.cli", "run", *map(str, args), "--results", str(killed)],
                            env=slow, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((killed / "rows").glob("*.parquet"))) < 1:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker, no chance to clean up
    proc.wait()
    done_before = len(list((killed / "rows").glob("*.parquet")))
    assert 1 <= done_before < 4
    assert not list((killed / "rows").glob(".*tmp"))  # nothing half-written is left as a row
    resumed = subprocess.run([sys.executable, "-m", "dsbench.cli", "run", *map(str, args), "--results", str(killed)],
                             env={**os.environ, **env}, capture_output=True, text=True)
    assert f"{done_before} already done" in resumed.stdout
    clean = tmp_path / "clean"
    subprocess.run([sys.executable, "-m", "dsbench.cli", "run", *map(str, args), "--results", str(clean)],
                   env={**os.environ, **env}, capture_output=True, text=True, check=True)
    a, b = rows(killed)[DETERMINISTIC], rows(clean)[DETERMINISTIC]
    assert len(a) == 4
    pd.testing.assert_frame_equal(a, b)


def test_in_process_runner_matches_the_protocol(tmp_path, toy_dataset):
    from dsbench.executors.local import LocalExecutor
    from dsbench.runner import make_jobs, run_jobs
    from dsbench.evaluation import Evaluation, EVALUATORS
    from dsbench.baseline import LinearDS
    from dsbench.loaders import load_path

    store = ResultsStore(tmp_path / "r")
    jobs = make_jobs(["linear"], [str(toy_dataset)], [0])
    summary = run_jobs(jobs, store, executor=LocalExecutor(1), timeout=300, progress=False)
    assert summary.ok == 1
    row = store.load().iloc[0]
    demos = load_path(toy_dataset)
    expected = Evaluation(LinearDS().fit(demos), demos).run({"dtw": EVALUATORS["dtw"], "rmse": EVALUATORS["rmse"]})
    assert row["dtw"] == pytest.approx(expected["dtw"]["mean"], rel=1e-9)
    assert row["rmse_std"] == pytest.approx(expected["rmse"]["std"], rel=1e-9)
    # a changed dataset file is a different job (the data's content hash is in the cache key) ...
    lines = (toy_dataset / "demo0.csv").read_text().splitlines()
    t, x0, x1 = lines[5].split(",")
    lines[5] = ",".join([t, repr(float(x0) + 0.5), x1])
    (toy_dataset / "demo0.csv").write_text("\n".join(lines) + "\n")
    changed = make_jobs(["linear"], [str(toy_dataset)], [0])[0].key
    assert changed != jobs[0].key
    # ... while a cosmetic edit that leaves the data as it was is not
    (toy_dataset / "demo0.csv").write_text((toy_dataset / "demo0.csv").read_text().replace("t,x0,x1", "t, x0, x1"))
    assert make_jobs(["linear"], [str(toy_dataset)], [0])[0].key == changed


def test_the_machine_line_tells_apart_cpus_that_a_vm_names_alike():
    from dsbench.provenance import cpu_line, machine

    zen3 = "processor\t: 0\ncpu family\t: 25\nmodel\t\t: 1\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx avx2 fma\n"
    zen4 = zen3.replace("model\t\t: 1", "model\t\t: 17").replace("avx2 fma", "avx2 fma avx512f avx512bw")
    assert cpu_line(zen3, "x86_64") == "AMD EPYC (family 25 model 1, AVX2)"
    assert cpu_line(zen4, "x86_64") == "AMD EPYC (family 25 model 17, AVX-512)"
    assert cpu_line("", "aarch64") == "aarch64"  # no /proc/cpuinfo fields: the platform's name
    line = machine()
    assert " cores | Python " in line and "OpenBLAS " in line  # numpy is loaded here: its kernels are named

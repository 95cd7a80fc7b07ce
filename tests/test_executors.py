"""Executors: Ray gives the local executor's rows; a worker killed mid-job loses and doubles nothing."""

import importlib
import os
import signal
import sys
import threading
import time

import pandas as pd
import pytest

from dsbench.results import ResultsStore
from dsbench.runner import make_jobs, run_jobs

from throwaway import make_package

METRICS = ["key", "learner", "dataset", "seed", "params", "status", "rmse", "dtw", "frechet", "final", "convergence"]


@pytest.fixture
def plugin_env(tmp_path, monkeypatch):
    root = make_package(tmp_path / "site")
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    importlib.invalidate_caches()
    yield root
    sys.modules.pop("dsbench_throwaway", None)


@pytest.fixture(scope="module")
def ray_executor_factory():
    ray = pytest.importorskip("ray")
    made = []

    def make():
        from dsbench.executors.ray import RayExecutor

        if not ray.is_initialized():
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"PYTHONPATH": os.environ["PYTHONPATH"]}})
        ex = RayExecutor(max_in_flight=2)
        made.append(ex)
        return ex

    yield make
    if ray.is_initialized():
        ray.shutdown()


def kill_first_worker(pid_dir, stop):
    while not stop.is_set():
        pids = os.listdir(pid_dir)
        if pids:
            os.kill(int(pids[0]), signal.SIGKILL)
            return
        time.sleep(0.05)


def sweep_jobs(toy_dataset):
    return make_jobs(["decay", "linear"], [str(toy_dataset)], [0, 1], {"decay": [{"rate": 1.0}, {"rate": 2.0}]})


def test_ray_sweep_matches_the_local_one_and_survives_a_killed_worker(plugin_env, tmp_path, toy_dataset,
                                                                      ray_executor_factory, monkeypatch):
    from dsbench.executors.local import LocalExecutor

    jobs = sweep_jobs(toy_dataset)
    assert len(jobs) == 6 and len({j.key for j in jobs}) == 6
    local = ResultsStore(tmp_path / "local")
    assert run_jobs(jobs, local, executor=LocalExecutor(2), timeout=300, progress=False).ok == 6

    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    monkeypatch.setenv("THROWAWAY_PID_DIR", str(pid_dir))
    monkeypatch.setenv("THROWAWAY_SLOW_FIT", "2")
    ray_store = ResultsStore(tmp_path / "ray")
    stop = threading.Event()
    killer = threading.Thread(target=kill_first_worker, args=(pid_dir, stop), daemon=True)
    killer.start()
    ex = ray_executor_factory()
    summary = run_jobs(jobs, ray_store, executor=ex, timeout=300, progress=False)
    stop.set()
    assert summary.ok == 6 and summary.failed == 0
    a = local.load().sort_values("key")[METRICS].reset_index(drop=True)
    b = ray_store.load().sort_values("key")[METRICS].reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    again = run_jobs(jobs, ray_store, executor=ray_executor_factory(), timeout=300, progress=False)
    assert again.cached == 6 and again.ok == 0
    assert len(list((tmp_path / "ray" / "rows").glob("*.parquet"))) == 6


def test_local_worker_killed_mid_job_is_run_again(plugin_env, tmp_path, toy_dataset, monkeypatch):
    from dsbench.executors.local import LocalExecutor

    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    monkeypatch.setenv("THROWAWAY_PID_DIR", str(pid_dir))
    monkeypatch.setenv("THROWAWAY_SLOW_FIT", "1")
    stop = threading.Event()
    threading.Thread(target=kill_first_worker, args=(pid_dir, stop), daemon=True).start()
    jobs = make_jobs(["decay"], [str(toy_dataset)], [0, 1])
    store = ResultsStore(tmp_path / "r")
    summary = run_jobs(jobs, store, executor=LocalExecutor(1), timeout=300, progress=False)
    stop.set()
    assert summary.ok == 2 and summary.failed == 0
    assert len(os.listdir(pid_dir)) >= 2  # a second worker took the killed job
    assert sorted(store.load()["seed"]) == [0, 1]


def _running(pid: int) -> bool:
    """Whether process pid still runs: an exited orphan stays a zombie until its new parent reaps it, which a
    container's first process may never do."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_worker_leaves_quietly_when_its_driver_is_killed_mid_job(plugin_env, tmp_path, toy_dataset):
    """SIGKILL the driver while its worker sleeps in a 60 s fit: the worker is gone within seconds, and says nothing."""
    import subprocess

    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    driver = ("from dsbench.executors.local import LocalExecutor\n"
              "from dsbench.results import ResultsStore\n"
              "from dsbench.runner import make_jobs, run_jobs\n"
              f"jobs = make_jobs(['decay'], [{str(toy_dataset)!r}], [0])\n"
              f"run_jobs(jobs, ResultsStore({str(tmp_path / 'r')!r}), executor=LocalExecutor(1), timeout=300,"
              " progress=False)\n")
    env = {**os.environ, "THROWAWAY_PID_DIR": str(pid_dir), "THROWAWAY_SLOW_FIT": "60"}
    proc = subprocess.Popen([sys.executable, "-c", driver], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not os.listdir(pid_dir) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert os.listdir(pid_dir), "the driver's worker never started its job"
    worker = int(os.listdir(pid_dir)[0])
    proc.kill()
    proc.wait()
    gone = time.monotonic() + 10
    while time.monotonic() < gone and _running(worker):
        time.sleep(0.1)
    if _running(worker):
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the worker outlived its killed driver by 10 s")
    # the worker held the driver's stderr: it is closed now, and holds no traceback
    assert b"Traceback" not in proc.stderr.read()


@pytest.mark.parametrize("executor", ["local", "inline"])
def test_a_learners_warm_up_is_paid_once_per_process_and_never_timed(plugin_env, tmp_path, toy_dataset, monkeypatch,
                                                                     executor):
    from dsbench.executors import make_executor

    marks = tmp_path / "warm"
    marks.mkdir()
    monkeypatch.setenv("THROWAWAY_WARM_UP", str(marks))  # Decay.warm_up sleeps 1 s and logs its pid
    monkeypatch.setattr("dsbench.executors.warm._warm", set())  # the inline executor's process is this one
    jobs = make_jobs(["decay"], [str(toy_dataset)], [0, 1, 2])
    store = ResultsStore(tmp_path / "r")
    summary = run_jobs(jobs, store, executor=make_executor(executor, workers=1), timeout=300, progress=False)
    assert summary.ok == 3
    logs = [p.read_text() for p in marks.iterdir()]
    assert logs == ["warm\n"]  # one process, one warm-up for its three jobs
    assert (store.load()["fit_s"] < 0.5).all()  # the first job's fit does not carry the 1 s

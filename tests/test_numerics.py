"""Portable numerics (dsbench/numerics.py): a run can pin every numeric library to code paths that all x86-64 CPUs
with AVX2 and FMA share; the pins reach the workers and the libraries, the rows say which numerics made them, and
rows of the two modes never stand in for each other."""

import dataclasses
import subprocess
import sys

import pytest

from dsbench import numerics
from dsbench.errors import DsbenchError
from dsbench.results import ResultsStore
from dsbench.runner import make_jobs, run_jobs
from dsbench.sweep import load_run_file

needs_portable = pytest.mark.skipif(numerics.supported() is not None, reason=str(numerics.supported()))

FLAGS = "flags\t\t: fpu sse sse2 avx fma avx2 bmi2\n"


def test_only_x86_64_cpus_with_avx2_and_fma_can_run_portable():
    assert numerics.supported(FLAGS, "x86_64") is None
    assert "lacks avx2, fma" in numerics.supported("flags\t: fpu sse sse2 avx\n", "x86_64")
    assert "x86-64" in numerics.supported(FLAGS, "aarch64")


def _probe(env: dict, before: str = "") -> dict:
    """What a fresh interpreter's libraries chose, after ``before`` and then ``import dsbench``."""
    code = f"""{before}
import json, os, sys
import dsbench
from dsbench import numerics
import numba, torch
from threadpoolctl import threadpool_info
from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
from torch._inductor import config, cpu_vec_isa
torch.set_num_threads(1)
torch.ones(8, 8) @ torch.ones(8, 8)  # MKL_VERBOSE prints the branch this product took
print(json.dumps({{"mode": numerics.current(), "problem": numerics.PROBLEM, "aten": torch.backends.cpu.get_cpu_capability(),
                  "inductor": str(cpu_vec_isa.pick_vec_isa()), "march": config.cpp.march, "numba": numba.config.CPU_NAME,
                  "numba_features": numba.config.CPU_FEATURES,
                  "numpy": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)],
                  "openblas": sorted({{i.get("architecture") for i in threadpool_info()
                                      if i.get("internal_api") == "openblas"}})}}))
"""
    import json
    import os

    base = {k: v for k, v in os.environ.items() if k not in numerics.PINS and k != numerics.ENV}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**base, "MKL_VERBOSE": "1", **env})
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    report["mkl"] = [w for w in out.stdout.split() if w.startswith("CNR:")]
    return report


@needs_portable
def test_portable_pins_reach_every_library_when_dsbench_is_imported_first():
    pinned = _probe({numerics.ENV: "portable"})
    assert pinned["mode"] == "portable" and pinned["problem"] is None
    assert pinned["aten"] == "AVX2" and pinned["inductor"] == "avx2" and pinned["march"] == "haswell"
    assert pinned["numba"] == "haswell" and pinned["numba_features"] == "" and pinned["openblas"] in (["Haswell"], [])
    assert not [f for f in pinned["numpy"] if "512" in f or f == "X86_V4"], pinned["numpy"]  # no AVX-512 loops
    assert pinned["mkl"] == ["CNR:COMPATIBLE"]
    native = _probe({})
    assert native["mode"] == "native" and native["march"] is None and native["mkl"] == ["CNR:OFF"]
    assert native["numba_features"] is None  # numba's default: the host's


@needs_portable
def test_asked_for_too_late_a_process_stays_native_and_says_why():
    late = _probe({numerics.ENV: "portable"}, before="import numpy")
    assert late["mode"] == "native" and "came after numpy had loaded" in late["problem"]
    assert late["mkl"] == ["CNR:OFF"]


def test_a_run_file_names_its_numerics(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('datasets = ["lasa/Line"]\nnumerics = "portable"\n[learners.linear]\n')
    assert load_run_file(good).numerics == "portable"
    bad = tmp_path / "bad.toml"
    bad.write_text('datasets = ["lasa/Line"]\nnumerics = "fast"\n[learners.linear]\n')
    with pytest.raises(DsbenchError, match=r"bad.toml: unknown numerics 'fast' \(use native or portable\)"):
        load_run_file(bad)


@needs_portable
def test_rows_of_each_numerics_are_their_own_and_the_table_says_which(cli, tmp_path, toy_dataset):
    results = tmp_path / "res"
    run = ("run", "-l", "linear", "-d", toy_dataset, "-s", "0", "--results", results, "-q")
    portable = cli(*run, "--numerics", "portable")
    assert "1 ok, 0 failed, 0 already done" in portable.stdout, portable.stderr
    # the native job is another job (its key differs), not the portable row served again
    native = cli(*run)
    assert "1 ok, 0 failed, 0 already done" in native.stdout, native.stderr
    assert "0 ok, 0 failed, 1 already done" in cli(*run, env={numerics.ENV: "portable"}).stdout
    rows = ResultsStore(results).load()
    assert sorted(rows["numerics"]) == ["native", "portable"] and rows["key"].nunique() == 2
    board = cli("leaderboard", "--results", results, "-m", "dtw")
    assert board.returncode == 0, board.stderr
    assert "Numerics:" not in board.stdout  # the later row (native) supersedes the portable one: a native table
    # --numerics keeps one kind of row: the portable row, although the native one is newer
    kept = cli("leaderboard", "--results", results, "-m", "dtw", "--numerics", "portable")
    assert kept.returncode == 0, kept.stderr
    assert "Numerics: portable (the same code paths" in kept.stdout and "from 1 jobs" in kept.stdout
    only = tmp_path / "portable-only"
    cli(*run[:-3], "--results", only, "-q", "--numerics", "portable")
    assert "Numerics: portable (the same code paths" in cli("leaderboard", "--results", only).stdout
    missing = cli("leaderboard", "--results", only, "--numerics", "native")
    assert missing.returncode == 2 and missing.stderr.strip().splitlines() == [
        f"dsbench: error: no rows of native numerics in {only}; `dsbench run --numerics native` makes them"]
    page = tmp_path / "page"  # the report reads the rows the same way, and writes nothing when none is left
    refused = cli("report", "--results", only, "-o", page, "--numerics", "native", "--no-sim", "--no-fields", "-q")
    assert refused.returncode == 2 and "no rows of native numerics" in refused.stderr and not page.exists()


def test_a_job_whose_worker_ran_other_numerics_fails_with_the_reason(tmp_path, toy_dataset):
    from dsbench.executors.inline import InlineExecutor

    # as if its worker had started without the switches: this process is native
    jobs = [dataclasses.replace(job, numerics="portable") for job in make_jobs(["linear"], [str(toy_dataset)], [0])]
    summary = run_jobs(jobs, ResultsStore(tmp_path / "res"), executor=InlineExecutor(), progress=False)
    assert summary.failed == 1
    row = ResultsStore(tmp_path / "res").load().iloc[0]
    assert row["status"] == "failed" and row["error"] == "the job asked for portable numerics, its worker ran native"


def test_refused_runs_say_why_in_one_line(cli, tmp_path, toy_dataset):
    run = ("run", "-l", "linear", "-d", toy_dataset, "-s", "0", "--results", tmp_path / "res", "-q")
    inline = cli(*run, "--numerics", "portable", "--executor", "inline")
    assert inline.returncode == 2 and "Traceback" not in inline.stderr
    assert "--executor inline runs the jobs in this process, whose numerics are native" in inline.stderr
    clash = cli(*run, "--numerics", "portable", env={"MKL_CBWR": "AUTO"})
    assert clash.returncode == 2 and "environment sets MKL_CBWR=AUTO: unset them" in clash.stderr
    assert not (tmp_path / "res").exists() or not list((tmp_path / "res").rglob("*.parquet"))


def test_a_pinned_worker_on_a_cpu_without_avx2_refuses_its_jobs_before_compiling(monkeypatch, toy_dataset):
    from dsbench import worker

    for name, value in numerics.PINS.items():  # a worker a cluster started with the pins, on an older CPU
        monkeypatch.setenv(name, value)
    monkeypatch.setattr(numerics, "supported", lambda: "portable numerics need a CPU with AVX2 and FMA (this one lacks avx2)")
    compiled = []
    monkeypatch.setattr("dsbench.metrics.dtw", lambda *a: compiled.append(a))
    worker.warm_up()
    assert compiled == []
    job = dataclasses.asdict(make_jobs(["linear"], [str(toy_dataset)], [0], numerics="native")[0])
    result = worker.execute(job)
    assert result == {"status": "failed", "error": "portable numerics on this worker's machine: portable numerics need "
                                                   "a CPU with AVX2 and FMA (this one lacks avx2)"}
    monkeypatch.setattr(numerics, "supported", lambda: None)
    assert worker.execute(job)["status"] == "ok"


def test_figures_read_and_run_the_rows_of_their_processs_numerics(cli, tmp_path, monkeypatch):
    from dsbench.figures.context import FigureContext

    native = FigureContext(tmp_path / "res").jobs("linear", ["lasa/GShape"])[1]
    assert [j.numerics for j in native] == ["native"]
    for name, value in numerics.PINS.items():  # a process started with the pins: its figures are portable
        monkeypatch.setenv(name, value)
    store, jobs = FigureContext(tmp_path / "res").jobs("linear", ["lasa/GShape"])
    assert [j.numerics for j in jobs] == ["portable"]
    assert native[0].key != jobs[0].key  # a native row never stands in for a portable figure's
    assert FigureContext(tmp_path / "res", numerics="native").numerics == "native"
    for name in numerics.PINS:
        monkeypatch.delenv(name)
    clash = cli("figures", "--only", "table1", "--no-train", "--results", tmp_path / "res",
                env={numerics.ENV: "portable", "MKL_CBWR": "AUTO"})
    assert clash.returncode == 2 and "Traceback" not in clash.stderr
    assert "environment sets MKL_CBWR=AUTO: unset them" in clash.stderr


def test_a_portable_run_file_on_a_cpu_without_avx2_says_how_to_run_it_natively(monkeypatch):
    from dsbench import cli

    monkeypatch.setattr(numerics, "supported", lambda *a: "portable numerics need an x86-64 CPU (this one is arm64)")
    with pytest.raises(DsbenchError, match=r"this one is arm64\); --numerics native runs the jobs"):
        cli._numerics_of_run("portable", "local")
    assert cli._numerics_of_run("native", "local") == "native"

"""The results cache keys on what changes a result: the code itself, the data, the job; never on
version strings alone, and never on how a path was spelled."""


import pandas as pd

from dsbench import provenance
from dsbench.leaderboard import fmt, render
from dsbench.results import ResultsStore

from throwaway import PLUGIN_SOURCE, make_package


def test_a_plugin_edited_without_a_version_bump_is_run_again(cli, tmp_path, toy_dataset):
    site = make_package(tmp_path / "site")
    env = {"PYTHONPATH": str(site)}
    results = tmp_path / "res"
    first = cli("run", "-l", "decay", "-d", toy_dataset, "-s", "0", "--results", results, "-q", env=env)
    assert "1 ok, 0 failed, 0 already done" in first.stdout, first.stderr
    again = cli("run", "-l", "decay", "-d", toy_dataset, "-s", "0", "--results", results, "-q", env=env)
    assert "0 ok, 0 failed, 1 already done" in again.stdout
    # same distribution version (0.3.1), different code: the old row must not be served
    make_package(site, source=PLUGIN_SOURCE.replace("return -self.rate * self", "return -2.0 * self.rate * self"))
    edited = cli("run", "-l", "decay", "-d", toy_dataset, "-s", "0", "--results", results, "-q", env=env)
    assert "1 ok, 0 failed, 0 already done" in edited.stdout, edited.stderr
    rows = ResultsStore(results).load()
    assert len(rows) == 2 and rows["code"].nunique() == 2 and rows["versions"].nunique() == 1
    # the table shows the new row only, and says the old one was left out
    board = cli("leaderboard", "--results", results, "-m", "dtw", env=env)
    assert board.returncode == 0, board.stderr
    assert "from 1 jobs" in board.stdout and "Left out 1 stale row of" in board.stdout and "(decay 1)" in board.stdout
    old_dtw, new_dtw = (fmt(v) for v in rows.sort_values("date")["dtw"])
    assert old_dtw != new_dtw and f"| toy | {new_dtw} ±" in board.stdout and f"| toy | {old_dtw} ±" not in board.stdout
    # edited once more and not rerun: no row is current, so there is no table to make
    make_package(site, source=PLUGIN_SOURCE.replace("return -self.rate * self", "return -3.0 * self.rate * self"))
    none = cli("leaderboard", "--results", results, env=env)
    assert none.returncode == 2 and "every row in" in none.stderr and "Traceback" not in none.stderr, none.stderr


def test_package_hash_follows_the_source_files(tmp_path, monkeypatch):
    pkg = tmp_path / "hashme_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "core.py").write_text("A = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = provenance.package_hash("hashme_pkg.core")
    provenance.package_hash.cache_clear()
    assert provenance.package_hash("hashme_pkg") == before  # stable
    (pkg / "core.py").write_text("A = 2\n")
    provenance.package_hash.cache_clear()
    assert provenance.package_hash("hashme_pkg") != before
    provenance.package_hash.cache_clear()


def test_dsbench_protocol_code_is_in_the_hash_and_presentation_is_not(tmp_path):
    from pathlib import Path

    import dsbench

    root = Path(dsbench.__file__).parent
    full = provenance._hash_tree(root, provenance.PRESENTATION_ONLY)
    copy = tmp_path / "dsbench"
    for f in root.rglob("*.py"):
        if "__pycache__" not in f.parts:
            (copy / f.relative_to(root)).parent.mkdir(parents=True, exist_ok=True)
            (copy / f.relative_to(root)).write_bytes(f.read_bytes())
    assert provenance._hash_tree(copy, provenance.PRESENTATION_ONLY) == full
    (copy / "leaderboard.py").write_text("# a table change\n")
    assert provenance._hash_tree(copy, provenance.PRESENTATION_ONLY) == full
    (copy / "metrics.py").write_text((copy / "metrics.py").read_text() + "\n# a metric change\n")
    assert provenance._hash_tree(copy, provenance.PRESENTATION_ONLY) != full


def test_one_dataset_however_its_path_is_spelled(tmp_path, toy_dataset, monkeypatch):
    from dsbench.executors.local import LocalExecutor
    from dsbench.runner import make_jobs, run_jobs

    monkeypatch.chdir(toy_dataset.parent)
    jobs = make_jobs(["linear"], ["toy", "toy/", str(toy_dataset), "./toy"], [0])
    assert len(jobs) == 1 and jobs[0].dataset == toy_dataset.resolve().as_posix()
    store = ResultsStore(tmp_path / "r")
    run_jobs(jobs, store, executor=LocalExecutor(1), timeout=300, progress=False)
    md = render(store.load(), "md", metrics=("dtw",))
    assert "| toy |" in md and str(toy_dataset) not in md  # tables show the short name
    # the same files somewhere else are the same data, but a different path: moved data reruns
    other = make_jobs(["linear"], [str(toy_dataset)], [0])[0]
    assert other.key == jobs[0].key


def test_a_regenerated_registered_dataset_is_a_new_job(monkeypatch):
    import dsbench.lasa
    from dsbench.runner import make_jobs

    key = make_jobs(["linear"], ["lasa/GShape"], [0])[0].key
    real = dsbench.lasa.load_shape

    def shifted(shape):
        from dsbench.data import demo_set

        demos = real(shape)
        raw = [(d.t, d.x.copy(), d.xd) for d in demos]
        raw[0][1][1, 0] += 1.0  # one sample of one demo moved by 1 mm
        return demo_set(demos.name, raw, goal=[0.0, 0.0], units=demos.units)

    monkeypatch.setattr(dsbench.lasa, "load_shape", shifted)
    assert make_jobs(["linear"], ["lasa/GShape"], [0])[0].key != key


def test_leaderboard_does_not_rank_learners_without_ok_jobs_and_says_when_coverage_differs():
    def row(learner, seed, status="ok", dtw=1.0):
        return {"key": f"{learner}{seed}", "learner": learner, "params": "{}", "dataset": "lasa/X", "seed": seed,
                "status": status, "error": "", "dtw": dtw, "values": '{"dtw": [%s]}' % dtw if status == "ok" else "{}",
                "units": '{"dtw": "mm"}', "date": "d"}

    df = pd.DataFrame([row("a", 0), row("a", 1), row("b", 0, dtw=5.0), row("dead", 0, status="failed")])
    md = render(df, "md", metrics=("dtw",))
    dead = next(line for line in md.splitlines() if line.startswith("| **dead**"))
    assert "(–)" in dead and "0/1" in dead
    assert "different datasets × seeds" in md and "a 2 jobs (1 datasets, 2 seeds)" in md
    same = pd.DataFrame([row("a", 0), row("b", 0, dtw=5.0)])
    assert "different datasets" not in render(same, "md", metrics=("dtw",))


def test_rewritten_tables_and_figures_do_not_make_the_revision_dirty(tmp_path):
    import shutil
    import subprocess

    repo = tmp_path / "repo"
    (repo / "dsbench").mkdir(parents=True)
    shutil.copy(provenance.__file__, repo / "dsbench" / "provenance.py")
    for folder in ("leaderboards", "docs/gallery", "benchmarks"):
        (repo / folder).mkdir(parents=True)
    files = ["leaderboards/lasa.md", "leaderboards/lasa.csv", "leaderboards/run.toml", "docs/gallery/fig4.png",
             "benchmarks/speed.jsonl", "benchmarks/reproducibility.jsonl", "benchmarks/speed.py"]
    for name in files:
        (repo / name).write_text("v1\n")
    git = ["git", "-C", str(repo), "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "-A"], check=True)
    subprocess.run([*git, "commit", "-qm", "x"], check=True)

    def revision():
        code = "import provenance; print(provenance.git_revision())"
        return subprocess.run(["python3", "-c", code], cwd=repo / "dsbench", capture_output=True, text=True,
                              check=True).stdout.strip()

    for name in ("leaderboards/lasa.md", "leaderboards/lasa.csv", "docs/gallery/fig4.png", "benchmarks/speed.jsonl",
                 "benchmarks/reproducibility.jsonl"):
        (repo / name).write_text("v2\n")
    assert not revision().endswith("-dirty")
    (repo / "benchmarks/speed.py").write_text("v2\n")  # the bench script is code
    assert revision().endswith("-dirty")
    (repo / "benchmarks/speed.py").write_text("v1\n")
    assert not revision().endswith("-dirty")
    (repo / "leaderboards/run.toml").write_text("v2\n")  # a run file is an input
    assert revision().endswith("-dirty")

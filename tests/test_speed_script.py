"""benchmarks/speed.py: the ratios compare learners of one run, and a target is met only if every run meets it."""

import pytest


@pytest.fixture(scope="module")
def speed(benchmark_script):
    return benchmark_script("speed")


def report(linear_us, il2s_fit, il2s_us, clf_us=5.0, neum_us=5.0):
    rows = [("linear", 0.01, linear_us), ("il2s", il2s_fit, il2s_us), ("clf_gmr", 0.5, clf_us), ("neum_gpr", 10.0, neum_us)]
    return {"machine": "m", "git": "abc", "learners": [{"learner": n, "fit_s": f, "infer_us": u} for n, f, u in rows]}


def test_the_query_ratio_is_to_linear_of_the_same_run(speed):
    assert speed.figures(report(2.0, 15.0, 5.0))["il2s"]["infer_ratio"] == 2.5
    assert speed.figures(report(1.0, 15.0, 5.0))["il2s"]["infer_ratio"] == 5.0


def test_a_target_is_met_only_when_every_run_meets_it(speed):
    text = speed.summary([report(2.0, 15.0, 5.0), report(2.0, 15.0, 5.0)])
    assert "il2s fit_s <= 20 s: met" in text and "il2s infer_ratio <= 3 x linear: met" in text
    text = speed.summary([report(2.0, 15.0, 5.0), report(2.0, 21.0, 7.0)])  # the second run misses both
    assert "il2s fit_s <= 20 s: NOT met in 2 run(s) (worst 21)" in text
    assert "il2s infer_ratio <= 3 x linear: NOT met in 2 run(s) (worst 3.5)" in text
    # the median column: of 15 and 21, 18
    line = next(l for l in text.splitlines() if l.startswith("il2s") and "fit_s" in l)
    assert line.split()[-1] == "18"

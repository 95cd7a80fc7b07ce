"""benchmarks/reproducibility.py: a fingerprint sees the last bit of an accuracy metric and no timing, and a record
is compared only with other machines' records of the same numerics and code."""

import pytest


@pytest.fixture(scope="module")
def repro(benchmark_script):
    return benchmark_script("reproducibility")


def test_a_fingerprint_sees_the_last_bit_of_an_accuracy_metric_and_no_timing(repro):
    import numpy as np

    values = {"dtw": [40.0, 50.0], "convergence": [1.0, 1.0], "fit_s": [3.0], "infer_us": [2.0]}
    base = repro.fingerprint(values)
    assert repro.fingerprint({**values, "fit_s": [4.0], "infer_us": [9.0]}) == base
    assert repro.fingerprint({**values, "dtw": [40.0, float(np.nextafter(50.0, 60.0))]}) != base


def record(machine, mode, fp, code="c1", dataset="lasa/GShape", seed=0):
    return {"machine": machine, "mode": mode, "dataset": dataset, "seed": seed,
            "jobs": {"il2s": {"fingerprint": fp, "dtw": 45.0, "code": {"dsbench": code}}}}


def test_records_compare_with_other_machines_of_the_same_numerics_data_and_code(repro):
    now = record("avx2-vm", "portable", "aaa")
    earlier = [record("avx512-vm", "portable", "aaa"), record("intel-vm", "portable", "bbb"),
               record("avx512-vm", "native", "ccc"),           # another mode: not compared
               record("old-vm", "portable", "ddd", code="c0"),  # other code: not compared
               record("avx2-vm", "portable", "eee"),            # this machine: not compared
               record("arm-vm", "portable", "fff", seed=1),     # another seed: not compared
               record("arm-vm", "portable", "ggg", dataset="lasa/Worm")]  # another dataset: not compared
    (line,) = repro.compare(now, earlier)
    assert "same as avx512-vm; DIFFERS from intel-vm" in line and "old-vm" not in line and "arm-vm" not in line
    (alone,) = repro.compare(now, earlier[2:])
    assert "no other machine's record at this code" in alone and "old-vm" not in alone
    (moved,) = repro.compare(now, [{**record("old-vm", "portable", "aaa", code="c0"), "git": "r0"}])
    assert moved.endswith("no other machine's record at this code; the same bits as old-vm at r0 (other code)")


def test_a_wide_check_counts_per_learner(repro):
    mine = [record("avx2-vm", "portable", "aaa", seed=0), record("avx2-vm", "portable", "bbb", seed=1),
            record("avx2-vm", "portable", "ccc", seed=2)]
    theirs = [record("avx512-vm", "portable", "aaa", seed=0), record("avx512-vm", "portable", "xxx", seed=1),
              record("avx512-vm", "portable", "ccc", code="c0", seed=2)]
    (line,) = repro.tally(mine, theirs)
    assert line.split() == ("portable il2s 3 jobs: 1 DIFFER, 1 the same as another machine's, 1 without another "
                            "machine's record at this code (1 of them the same bits at other code)").split()


def test_a_split_names_its_shapes(repro):
    assert repro._names(["lasa/six", "lasa/GShape"]) == {"lasa/Angle", "lasa/CShape", "lasa/GShape", "lasa/PShape",
                                                         "lasa/Sshape", "lasa/Worm"}

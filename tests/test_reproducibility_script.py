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


def record(machine, mode, fp, code="c1"):
    return {"machine": machine, "mode": mode, "jobs": {"il2s": {"fingerprint": fp, "dtw": 45.0, "code": {"dsbench": code}}}}


def test_records_compare_with_other_machines_of_the_same_numerics_and_code(repro):
    now = record("avx2-vm", "portable", "aaa")
    earlier = [record("avx512-vm", "portable", "aaa"), record("intel-vm", "portable", "bbb"),
               record("avx512-vm", "native", "ccc"),           # another mode: not compared
               record("old-vm", "portable", "ddd", code="c0"),  # other code: not compared
               record("avx2-vm", "portable", "eee")]            # this machine: not compared
    (line,) = repro.compare(now, earlier)
    assert "same as avx512-vm; DIFFERS from intel-vm" in line and "old-vm" not in line
    (alone,) = repro.compare(now, earlier[2:])
    assert "no other machine's record at this code" in alone and "old-vm" not in alone
    (moved,) = repro.compare(now, [{**record("old-vm", "portable", "aaa", code="c0"), "git": "r0"}])
    assert moved.endswith("no other machine's record at this code; the same bits as old-vm at r0 (other code)")

"""UR5e data (metres, demos starting at rest): every protocol start must reach the goal.

Regression test of 0.2.0: the Gaussian at the demos' starts learns A_k x ≈ 0 there (the demos
start at rest), its eigenvalue along the start direction fell to −0.056/s (demo duration 2.1 s),
and off the demos, where that Gaussian's tail wins the responsibilities, random starts of
ur5e/docking crawled: 13 of 100 ended 6-13 cm from the goal after 5× the demo length. The
``min_rate`` penalty at states around the demos removes the slow region.
"""

import numpy as np
import pytest

from dsbench import registry
from dsbench.evaluation import Evaluation
from dsbench_seds.learner import SEDS


@pytest.mark.parametrize("dataset", ["ur5e/docking"])
def test_every_protocol_start_converges_on_ur5e(dataset):
    demos = registry.datasets().get(dataset)()
    model = SEDS(verbose=False, max_iter=300).fit(demos)
    ev = Evaluation(model, demos, seed=0)
    assert ev.converged(ev.extended_finals).all()
    assert ev.converged(ev.random_finals).all(), np.linalg.norm(ev.random_finals, axis=1).max()


def test_min_rate_zero_is_the_plain_fit():
    """min_rate=0 is the 0.1 learner (no penalty): the slow region is back on ur5e/docking."""
    demos = registry.datasets().get("ur5e/docking")()
    model = SEDS(verbose=False, max_iter=300, min_rate=0.0).fit(demos)
    ev = Evaluation(model, demos, seed=0)
    assert not ev.converged(ev.random_finals).all()

"""LASA fits that once left protocol starts short of the goal: at the defaults they converge from every start.

A full default fit (about 20-30 s on 2 cores): the certificate alone does not bring a start home within
the protocol's horizon, the fitted flow has to, so only a real fit can show it. lasa/Sharpc seed 0 under
0.5.1 (no near-goal rate β) left 21 of 107 starts 0.66-3 mm short of the goal. (lasa/Sshape seed 0 still
leaves 17 of 100 random starts short under 0.7.0, issue 19: it is not listed until it converges.)
Training is chaotic across CPU families (the same code gives other bits on another CPU), so a failure
here on a new machine says: look at this fit, not necessarily that the code regressed.
"""

import pytest

from dsbench.evaluation import Evaluation, convergence_demos, convergence_random
from dsbench.lasa import load_shape
from dsbench_il2s.learner import IL2S


@pytest.mark.parametrize("shape, seed", [("Sharpc", 0)])
def test_a_default_fit_brings_every_protocol_start_home(shape, seed):
    demos = load_shape(shape)
    model = IL2S(seed=seed).fit(demos)
    ev = Evaluation(model, demos, seed=seed)
    assert convergence_demos(ev) == 1.0, "an extended reproduction ends outside the tolerance"
    assert convergence_random(ev) == 1.0, f"{100 * (1 - convergence_random(ev)):.0f} of 100 random starts end short"
    assert model.far_field_ == "free"  # no guided second training was needed: the fit is one training long

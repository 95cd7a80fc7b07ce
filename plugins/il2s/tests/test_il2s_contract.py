"""IL2S against the dsbench learner contract, and through the plugin registry."""

import numpy as np

from dsbench import registry
from dsbench.testing import check_learner, toy_demos
from dsbench_il2s.learner import IL2S


def test_check_learner():
    learner = check_learner(IL2S, epochs=80, subsample=2)
    assert learner.certified


def test_registered_lazily_under_its_name():
    assert "il2s" in registry.learners()
    assert registry.learners().get("il2s") is IL2S


def test_seed_changes_the_model():
    demos = toy_demos()
    x, _ = demos.stacked()
    a = IL2S(epochs=5, seed=0).fit(demos).predict(x)
    b = IL2S(epochs=5, seed=1).fit(demos).predict(x)
    assert not np.allclose(a, b)

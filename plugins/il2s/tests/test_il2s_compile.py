"""The compiled training step (``IL2S(compile=...)``): it computes what the eager step computes, a fit says how
it trained, "auto" compiles only fits long enough to repay it, and a missing compiler is an error or a fallback."""

import numpy as np
import pytest

import dsbench_il2s.learner as il2s
from dsbench.lasa import load_shape
from dsbench_il2s.learner import COMPILE_STEPS, IL2S

#: one batch per epoch (GShape's 7 demos, every 30th sample: 235 points), so the compiled fit traces one graph
SHORT = dict(epochs=2, subsample=30, candidates=1, checkpoints=1, far_field="free", seed=0, decay_rates=0)


@pytest.fixture(scope="module")
def gshape():
    return load_shape("GShape")


def test_a_compiled_fit_trains_on_the_loss_the_eager_one_does(gshape):
    compiled = IL2S(compile=True, **SHORT).fit(gshape)
    eager = IL2S(compile=False, **SHORT).fit(gshape)
    assert bool(compiled.state_dict()["trained_compiled"]) and not bool(eager.state_dict()["trained_compiled"])
    # epoch 0 is one step from the shared initial weights: the same loss up to rounding; epoch 1 follows one Adam
    # step on the compiled gradient, so it agrees only as far as the two gradients round alike
    a, b = compiled.loss_history_, eager.loss_history_
    assert a.shape == b.shape == (2,)
    assert abs(a[0] - b[0]) <= 1e-5 * b[0] and abs(a[1] - b[1]) <= 1e-3 * b[1]
    assert a[1] < a[0]  # and the step it took lowered the loss


def test_auto_compiles_only_a_fit_long_enough_to_repay_it_and_only_with_a_compiler(gshape, monkeypatch):
    assert not bool(IL2S(**SHORT).fit(gshape).state_dict()["trained_compiled"])  # 2 steps: eager
    monkeypatch.setattr(il2s, "_compiler_found", lambda: True)
    assert [il2s._compiles("auto", n) for n in (1, COMPILE_STEPS - 1, COMPILE_STEPS)] == [False, False, True]
    assert il2s._compiles(True, 1) and not il2s._compiles(False, 10 * COMPILE_STEPS)
    monkeypatch.setattr(il2s, "_compiler_found", lambda: False)
    assert not il2s._compiles("auto", 10 * COMPILE_STEPS)  # no compiler: auto falls back to eager training
    # and compile=True is refused before training, in one line that says why
    with pytest.raises(ValueError, match="compile=True needs a C\\+\\+ compiler"):
        IL2S(compile=True, **SHORT).fit(gshape)


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_a_bad_compile_setting_is_refused(gshape, bad):
    with pytest.raises(ValueError, match="compile must be one of"):
        IL2S(compile=bad, **SHORT).fit(gshape)


def test_a_run_file_or_dash_p_sets_compile_to_true_false_or_auto():
    # a run file and -p give JSON values: true and false are bools, which the default "auto" (a string) would
    # refuse by its type; the learner's param_choices accept exactly the three settings
    from dsbench.errors import DsbenchError

    for ok in ("auto", True, False):
        assert IL2S.validate_params({"compile": ok}).compile is ok
    for bad in (1, 0, "true", None):
        with pytest.raises(DsbenchError, match='parameter compile must be one of "auto", true, false, got'):
            IL2S.validate_params({"compile": bad})

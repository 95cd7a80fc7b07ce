"""LASA fits that once left protocol starts short of the goal: at the defaults they converge from every start.

A full default fit (about 20-30 s on 2 cores): the certificate alone does not bring a start home within
the protocol's horizon, the fitted flow has to, so only a real fit can show it. lasa/Sharpc seed 0 under
0.5.1 (no near-goal rate β) left 21 of 107 starts 0.66-3 mm short of the goal. lasa/Sshape seed 0 left 17
of 100 random starts 1.5-13 mm short under 0.7.0 (its flow obeys the certificate at α = 0.25 but decays too
slowly for the horizon); 0.7.1 answers such a fit with a faster certified decay (``IL2S._faster_decay``), and
since 0.9 the probe check that decides it rolls out the demos' own starts too (lasa/NShape seed 2), and
since 0.10 it is decided at the protocol's own time step.
lasa/NShape seed 0 reproduced its demos at 362 mm DTW under 0.7.1: five of its six copies strayed 600-1400 mm
at α = 0.25, though the tangent copy traces the N at 2α (0.8 scores every copy at faster rates too; the test
fits the three initialisations of 0.14, since 0.15's fourth traces the N at α).
Training is chaotic across CPU families (the same code gives other bits on another CPU), so a failure
here on a new machine says: look at this fit, not necessarily that the code regressed.
"""

import pytest

import numpy as np

from dsbench.evaluation import Evaluation, convergence_demos, convergence_random, dtw
from dsbench.lasa import load_shape
from dsbench_il2s.learner import IL2S


# lasa/Multi_Models_4 seed 1, compiled (0.12): its kept model brought all 64 probe starts of 0.11's check home and
# left 3 of the protocol's 100 random starts short; 256 probes see the 1.9 % of the box it strands
@pytest.mark.parametrize("shape, seed", [("Sharpc", 0), ("Multi_Models_4", 1)])
def test_a_default_fit_brings_every_protocol_start_home(shape, seed):
    demos = load_shape(shape)
    model = IL2S(seed=seed).fit(demos)
    ev = Evaluation(model, demos, seed=seed)
    assert convergence_demos(ev) == 1.0, "an extended reproduction ends outside the tolerance"
    assert convergence_random(ev) == 1.0, f"{100 * (1 - convergence_random(ev)):.0f} of 100 random starts end short"


def test_a_fit_that_once_left_a_demo_start_short_brings_every_start_home_and_keeps_its_rate_in_its_file(tmp_path):
    from dsbench.stability import check_certificate

    demos = load_shape("NShape")
    model = IL2S(seed=2).fit(demos)
    # with the survivors of 0.9 the kept copy brought every box and ball probe home but left the first demo's
    # own start 0.734 mm from the goal (tolerance 0.706): the probe check rolls out the demo starts too, and
    # 0.9.0 raised the rate past the selection's; 0.10's halving keeps a copy that brings them all home
    ev = Evaluation(model, demos, seed=2)
    assert convergence_demos(ev) == 1.0 and convergence_random(ev) == 1.0
    assert check_certificate(model, demos).ok  # V̇ ≤ −α'V − βε‖x‖² with the rate it answers with
    # the rate is part of the model file: the loaded model answers with it, not with the parameter α (0.16 keeps a
    # copy at α here; the next test keeps one at a faster rate)
    loaded = IL2S.load(model.save(tmp_path / "nshape.npz"))
    x = demos.stacked()[0][::50]
    assert loaded.alpha_ == model.alpha_ and (loaded.predict(x) == model.predict(x)).all()


def test_a_copy_that_strays_at_alpha_is_kept_at_the_faster_rate_that_reproduces_the_demos(tmp_path):
    from dsbench.stability import check_certificate

    demos = load_shape("NShape")
    # three initialisations, the default until 0.15: the fourth, which 0.15 adds, reproduces the N at α itself
    # (84.9 mm), so the default fit no longer needs the faster rate here
    model = IL2S(seed=0, candidates=3).fit(demos)
    sel = model.selection_
    _, kept = sel["kept"]
    at_alpha = sel["rate_error"][:, 0]  # every candidate's best checkpoint at the parameter α (NaN: stopped at the halving)
    assert sel["rates"][0] == model.alpha and model.alpha_ > model.alpha
    # the rate the selection gave the kept copy, or a faster one if it still stranded probe starts (``_faster_decay``)
    assert model.alpha_ >= sel["rates"][np.argmin(sel["rate_error"][kept])] > model.alpha
    # the kept copy at its rate reproduces the demos far better than any copy at α (0.7.1 kept 362 mm)
    assert sel["rate_error"][kept].min() < 0.5 * np.nanmin(at_alpha)
    ev = Evaluation(model, demos, seed=0)
    assert np.mean(dtw(ev)) < 0.5 * np.nanmin(at_alpha) and convergence_demos(ev) == 1.0 and convergence_random(ev) == 1.0
    assert check_certificate(model, demos).ok  # V̇ ≤ −α'V − βε‖x‖² with the faster α'
    loaded = IL2S.load(model.save(tmp_path / "nshape.npz"))
    assert loaded.alpha_ == model.alpha_

"""``warp_fallback``: a plain fit that reproduces the demos poorly, or strands probe starts, is fitted again with warped
and plain copies side by side, and the better of the two fits is kept, recorded, saved and loaded."""

import numpy as np
import pytest

import dsbench_il2s.learner as L
from dsbench.lasa import load_shape
from dsbench_il2s.learner import IL2S

TINY = dict(subsample=20, candidates=1, checkpoints=1, far_field="free", seed=0)
FALLBACK_KEYS = ("fallback_scores", "fallback_spread", "fallback_homes", "fallback_kept", "warp_plain_fit")


@pytest.fixture(scope="module")
def nshape():
    return load_shape("NShape")


def _alone(demos, **params):
    """A fit without the fallback, as the fallback's first or second fit runs."""
    return IL2S(warp_fallback=0.0, **TINY, **params).fit(demos)


def _same_state(model, other):
    ours = {k: v for k, v in model.state_dict().items() if k not in FALLBACK_KEYS}
    theirs = {k: v for k, v in other.state_dict().items() if k not in FALLBACK_KEYS}
    assert ours.keys() == theirs.keys()
    for k in theirs:
        a, b = np.asarray(ours[k]), np.asarray(theirs[k])
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), k


@pytest.mark.parametrize("first_epochs, second_epochs, kept", [(2, 60, "second"), (60, 1, "first")])
def test_a_poor_plain_fit_is_fitted_again_and_the_better_fit_kept(nshape, monkeypatch, tmp_path, first_epochs,
                                                                  second_epochs, kept):
    # the second fit trained much longer or much shorter than the first, so either may win, on any machine
    monkeypatch.setattr(L, "FALLBACK_WARP", {**L.FALLBACK_WARP, "epochs": second_epochs})
    model = IL2S(epochs=first_epochs, warp_fallback=1e-9, **TINY).fit(nshape)
    first = _alone(nshape, epochs=first_epochs)
    second = _alone(nshape, **L.FALLBACK_WARP)
    scores = [L._reproduction_error(m._path, nshape) for m in (first, second)]
    assert model.state_dict()["fallback_scores"].tolist() == scores  # both fits, as each would run alone
    assert (scores[1] < scores[0]) == (kept == "second")
    assert model.fallback_ == f"kept the {kept} fit" and bool(model.state_dict()["fallback_kept"]) == (kept == "second")
    chosen = second if kept == "second" else first
    _same_state(model, chosen)
    assert model.warped_ == chosen.warped_ and model.alpha_ == chosen.alpha_
    assert np.array_equal(model.loss_history_, chosen.loss_history_)
    probe = np.random.default_rng(5).normal(size=(40, 2)) * 30
    assert np.array_equal(model.predict(probe), chosen.predict(probe))
    assert not model.predict(np.zeros((1, 2))).any()  # the goal stays an exact equilibrium either way
    loaded = IL2S.load(model.save(tmp_path / "fallback.npz"))  # a plain model's parameters, either fit's state
    assert loaded.fallback_ == model.fallback_ and loaded.warped_ == model.warped_
    assert np.array_equal(loaded.predict(probe), model.predict(probe))


def test_the_second_fit_trains_three_of_its_copies_past_the_halving(nshape, monkeypatch):
    # one candidate, both anchors, warped and plain: four copies, of which FALLBACK_WARP's three survivors train on
    monkeypatch.setattr(L, "FALLBACK_WARP", {**L.FALLBACK_WARP, "epochs": 60})
    model = IL2S(epochs=2, warp_fallback=1e-9, **{**TINY, "checkpoints": 2}).fit(nshape)
    assert model.fallback_ == "kept the second fit"
    state = model.state_dict()
    scores, halving = state["selection_scores"], state["selection_halving_scores"]
    assert scores.shape == (2, 4) and state["selection_warped"].sum() == 2
    assert not np.isnan(halving).any() and (~np.isnan(scores[-1])).sum() == 3  # NaN: a copy stopped at the halving


def test_a_second_fit_that_strands_more_probe_starts_is_not_kept(nshape, monkeypatch):
    monkeypatch.setattr(L, "FALLBACK_WARP", {**L.FALLBACK_WARP, "epochs": 60})
    home = L._final_home
    # the second fit reproduces better (the test above), but here it brings fewer probe starts home
    monkeypatch.setattr(L, "_final_home", lambda state: home(state) - (0.5 if "warp_plain_fit" in state else 0.0))
    monkeypatch.setattr(IL2S, "_set_state", _marking(IL2S._set_state))
    model = IL2S(epochs=2, warp_fallback=1e-9, **TINY).fit(nshape)
    scores = model.state_dict()["fallback_scores"]
    assert scores[1] < scores[0] and model.fallback_ == "kept the first fit"


@pytest.mark.parametrize("second_strands", [False, True])
def test_a_plain_fit_that_strands_probe_starts_is_fitted_again_and_the_fit_bringing_more_home_kept(
        nshape, monkeypatch, second_strands):
    # the plain fit reproduces well (no threshold is crossed) but strands half the probe starts; the second fit
    # reproduces worse (1 epoch) and brings every probe home, or (second_strands) reproduces as well and brings fewer
    monkeypatch.setattr(L, "SPREAD_FALLBACK", np.inf)  # nor the demos' spread
    home = L._final_home
    monkeypatch.setattr(L, "_final_home", lambda state: home(state) - (
        (0.9 if second_strands else 0.0) if "warp_plain_fit" in state else 0.5))
    monkeypatch.setattr(IL2S, "_set_state", _marking(IL2S._set_state))
    monkeypatch.setattr(L, "FALLBACK_WARP", {**L.FALLBACK_WARP, "epochs": 60 if second_strands else 1})
    model = IL2S(epochs=60, warp_fallback=10.0, **TINY).fit(nshape)
    first = _alone(nshape, epochs=60)
    second = _alone(nshape, **L.FALLBACK_WARP)
    assert home(first._state) == home(second._state) == 1.0  # both bring every probe home unpatched
    homes = model.state_dict()["fallback_homes"].tolist()
    assert homes == pytest.approx([0.5, 0.1] if second_strands else [0.5, 1.0], abs=1e-12)
    plain, warped = model.state_dict()["fallback_scores"]
    assert plain == L._reproduction_error(first._path, nshape) and warped == L._reproduction_error(second._path, nshape)
    assert L._relative_error(plain, nshape) < 10.0  # the strand alone made the second fit
    if second_strands:  # it reproduces at least as well, but convergence comes first
        assert warped <= plain and model.fallback_ == "kept the first fit"
        _same_state(model, first)
    else:  # it reproduces worse, and is kept for bringing every start home
        assert warped > plain and model.fallback_ == "kept the second fit"
        _same_state(model, second)


def test_a_plain_fit_that_brings_every_probe_home_and_reproduces_well_is_not_fitted_again(nshape, monkeypatch):
    calls = []
    monkeypatch.setattr(L, "SPREAD_FALLBACK", np.inf)  # NShape's plain fits stray farther than its demos' spread
    monkeypatch.setattr(L, "FALLBACK_WARP", {**L.FALLBACK_WARP, "epochs": 1})
    fit = IL2S.fit
    monkeypatch.setattr(IL2S, "fit", lambda self, demos: calls.append(int(self.warp_layers)) or fit(self, demos))
    model = IL2S(epochs=60, warp_fallback=10.0, **TINY).fit(nshape)
    assert L._final_home(model.state_dict()) == 1.0 and calls == [0] and model.fallback_ == "not needed"


def _marking(set_state):
    """``_set_state`` that marks the states of fits with a warp (the fallback's second fit) for the tests above."""
    def wrapped(self, state):
        if int(self.warp_layers):
            state = {**state, "warp_plain_fit": np.array(True)}
        set_state(self, state)
    return wrapped


def test_no_second_fit_when_the_first_reproduces_well_enough_or_is_warped(nshape, monkeypatch):
    monkeypatch.setattr(L, "SPREAD_FALLBACK", np.inf)  # the relative threshold alone (the spread's rule: below)
    plain = _alone(nshape, epochs=2)
    relative = L._relative_error(L._reproduction_error(plain._path, nshape), nshape)
    assert relative > 0
    enough = IL2S(epochs=2, warp_fallback=relative * 1.001, **TINY).fit(nshape)
    assert enough.fallback_ == "not needed" and not any(k in enough.state_dict() for k in FALLBACK_KEYS)
    _same_state(enough, plain)
    warped = IL2S(epochs=2, warp_fallback=1e-9, warp_layers=1, warp_width=4, **TINY).fit(nshape)
    assert warped.fallback_ == "not needed"  # a fit with a warp is its own fallback


def test_the_relative_error_is_an_rms_distance_over_the_demos_reach(nshape):
    states, _ = nshape.stacked()
    reach = np.linalg.norm(states, axis=1).max()
    n = np.mean([len(d) for d in nshape])
    # a reproduction off by a constant 1 % of the reach at every one of its n samples scores √n · 0.01 · reach
    assert L._relative_error(np.sqrt(n) * 0.01 * reach, nshape) == pytest.approx(0.01, rel=1e-12)


@pytest.mark.parametrize("bad", [-0.1, float("nan")])
def test_a_bad_fallback_threshold_is_refused_before_training(bad):
    with pytest.raises(ValueError, match="warp_fallback"):
        IL2S(warp_fallback=bad)._check_params()


@pytest.mark.parametrize("margin, falls_back", [(0.999, True), (1.001, False)])
def test_a_fit_straying_farther_from_the_demos_than_they_do_from_one_another_is_fitted_again(
        nshape, monkeypatch, margin, falls_back):
    # under the relative threshold (10: never), the demos' spread alone decides: the rule's factor set just below or
    # just above the ratio of this fit's reproduction error to the spread
    monkeypatch.setattr(L, "FALLBACK_WARP", {**L.FALLBACK_WARP, "epochs": 1})
    plain = _alone(nshape, epochs=2)
    error, spread = L._reproduction_error(plain._path, nshape), L._demo_spread(nshape)
    assert L._relative_error(error, nshape) < 10.0 and 0 < spread < np.inf
    monkeypatch.setattr(L, "SPREAD_FALLBACK", margin * error / spread)
    model = IL2S(epochs=2, warp_fallback=10.0, **TINY).fit(nshape)
    if falls_back:
        assert model.fallback_ != "not needed"
        assert model.state_dict()["fallback_scores"][0] == error and model.state_dict()["fallback_spread"] == spread
    else:
        assert model.fallback_ == "not needed" and not any(k in model.state_dict() for k in FALLBACK_KEYS)
        _same_state(model, plain)


def test_the_demos_spread_is_their_mean_pairwise_dtw_and_infinite_for_one_demo(nshape):
    from dsbench.data import demo_set
    from dsbench.metrics import dtw

    demos = list(nshape)[:3]
    ordered = [dtw(a.x, b.x) for a in demos for b in demos if a is not b]  # both orders: DTW is symmetric
    three = demo_set("three", [(d.t, d.x) for d in demos])
    assert L._demo_spread(three) == pytest.approx(np.mean(ordered), rel=1e-12)
    same = demo_set("same", [(demos[0].t, demos[0].x)] * 2)
    assert L._demo_spread(same) == 0.0
    assert L._demo_spread(demo_set("one", [(demos[0].t, demos[0].x)])) == np.inf

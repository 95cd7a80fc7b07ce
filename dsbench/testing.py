"""Conformance suite for learner plugins: ``check_learner(LearnerClass, **params)``.

Every plugin's tests call it; a third-party author can too. It trains on a small synthetic
2-D demo set (or the one given) and asserts the contract of dsbench.learner with messages that
say what broke.
"""

from __future__ import annotations

import inspect
import json
import tempfile
from pathlib import Path

import numpy as np

from dsbench.data import DemoSet, demo_set
from dsbench.errors import ModelFileError, NotFittedError
from dsbench.learner import Learner, load_model, read_model_file


def toy_demos(n_demos: int = 3, samples: int = 150, seed: int = 0) -> DemoSet:
    """Smooth 2-D curves that sweep round a quarter turn into the origin (mm, s)."""
    rng = np.random.default_rng(seed)
    raw = []
    for i in range(n_demos):
        t = np.linspace(0.0, 3.0, samples)
        s = 1 - (10 * (t / 3) ** 3 - 15 * (t / 3) ** 4 + 6 * (t / 3) ** 5)  # minimum jerk 1 -> 0
        r0 = 40.0 + 5.0 * rng.standard_normal()
        phase = 0.4 + 0.2 * i
        ang = phase + 1.2 * s
        x = np.column_stack([r0 * s * np.cos(ang), r0 * s * np.sin(ang)])
        raw.append((t, x))
    return demo_set("toy/arc", raw, goal=[0.0, 0.0], units=("mm", "s"), source="dsbench.testing.toy_demos")


def check_learner(cls, demos: DemoSet | None = None, *, check_convergence: bool = True, **params) -> Learner:
    """Run the learner contract checks; returns the fitted learner for further plugin tests."""
    demos = demos if demos is not None else toy_demos()
    d = demos.dim
    name = cls.__name__
    assert issubclass(cls, Learner), f"{name} must subclass dsbench.Learner"

    # __init__: keyword-only hyperparameters, stored under their names, no learned state yet
    sig = inspect.signature(cls.__init__)
    for p in list(sig.parameters.values())[1:]:
        assert p.kind == p.KEYWORD_ONLY, f"{name}.__init__ parameter {p.name!r} must be keyword-only"
        assert p.default is not p.empty, f"{name}.__init__ parameter {p.name!r} needs a default"
    learner = cls(**params)
    got = learner.get_params()
    for key, value in params.items():
        assert got[key] == value, f"{name}.get_params()[{key!r}] is {got[key]!r}, expected {value!r}"
    json.dumps(got)  # parameters must fit in a model file header
    assert not learner.is_fitted, f"{name} looks fitted before fit() (dim_ set in __init__?)"
    learned = [k for k in vars(learner) if k.endswith("_") and not k.startswith("_")]
    assert not learned, f"{name}.__init__ sets learned attributes {learned}: __init__ must only store parameters"
    try:
        learner.predict(np.zeros((1, d)))
    except NotFittedError:
        pass
    else:
        raise AssertionError(f"{name}.predict before fit must raise dsbench.errors.NotFittedError")
    assert cls(**got).get_params() == got, f"{name}(**get_params()) does not reproduce the parameters"

    # fit returns self and leaves dim_
    fitted = learner.fit(demos)
    assert fitted is learner, f"{name}.fit must return self"
    assert learner.dim_ == d, f"{name}.fit must set dim_ = {d}"

    # predict: shapes, dtype, no mutation, batch/single agreement, equilibrium at the goal
    x, _ = demos.stacked()
    batch = x[:: max(1, len(x) // 64)].copy()
    before = batch.copy()
    out = learner.predict(batch)
    assert isinstance(out, np.ndarray), f"{name}.predict must return a numpy array, got {type(out).__name__}"
    assert out.shape == batch.shape, f"{name}.predict returned shape {out.shape} for input {batch.shape}"
    assert np.issubdtype(out.dtype, np.floating), f"{name}.predict must return floats, got {out.dtype}"
    assert np.array_equal(batch, before), f"{name}.predict modified its input"
    assert np.all(np.isfinite(out)), f"{name}.predict returned non-finite values at demo states"
    single = np.stack([learner.predict(batch[i : i + 1])[0] for i in range(0, len(batch), 8)])
    np.testing.assert_allclose(single, out[::8], rtol=1e-6, atol=1e-9 * demos.workspace_size,
                               err_msg=f"{name}: single-state and batch predict disagree")
    f0 = learner.predict(np.zeros((1, d)))
    assert np.all(np.isfinite(f0)) and np.linalg.norm(f0) <= 1e-9 * demos.workspace_size, \
        f"{name}.predict(0) = {f0} : the goal must be an equilibrium (exactly 0)"
    try:
        learner.predict(np.zeros((1, d + 1)))
    except ValueError:
        pass
    else:
        raise AssertionError(f"{name}.predict must raise ValueError on states of the wrong dimension")

    # determinism: the same parameters (and seed) give the same model
    again = cls(**got).fit(demos)
    np.testing.assert_allclose(again.predict(batch), out, rtol=1e-6, atol=1e-9 * demos.workspace_size,
                               err_msg=f"{name}: two fits with the same parameters differ (seed not used?)")

    # save/load: a safe file, loaded bit-identically, through the class and through the registry
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.npz"
        learner.save(path)
        meta, state = read_model_file(path)  # allow_pickle=False inside
        assert all(isinstance(v, np.ndarray) and v.dtype != object for v in state.values())
        loaded = cls.load(path)
        assert np.array_equal(loaded.predict(batch), out), f"{name}: a loaded model does not predict bit-identically"
        if learner.name:
            try:
                via_registry = load_model(path)
            except ModelFileError as exc:
                if "unknown learner" not in str(exc):
                    raise
            else:
                assert np.array_equal(via_registry.predict(batch), out)
        path.write_bytes(b"not a model")
        try:
            cls.load(path)
        except ModelFileError:
            pass
        else:
            raise AssertionError(f"{name}.load must raise ModelFileError on a corrupted file")

    # certificate
    if getattr(cls, "certified", False):
        from dsbench.stability import check_certificate

        report = check_certificate(learner, demos, n=500)
        assert report.ok, f"{name} declares a Lyapunov certificate that fails: {report.reason}"

    # convergence of the reproductions (a stable DS reaches its goal)
    if check_convergence:
        from dsbench.evaluation import Evaluation

        ev = Evaluation(learner, demos)
        dist = np.linalg.norm(ev.extended_finals, axis=1)
        assert np.all(dist <= 0.01 * demos.workspace_size), \
            f"{name}: reproductions end {dist.max():.3g} {demos.units[0]} from the goal after 5x the demo length"
    return learner

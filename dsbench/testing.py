"""Test helpers for plugins: the learner conformance suite and stand-ins for robot-side tests.

``check_learner(LearnerClass, **params)``: every plugin's tests call it; a third-party author can
too. It trains on a small synthetic 2-D demo set (or the one given) and asserts the contract of
dsbench.learner with messages that say what broke.

``KinematicArm`` and ``LinearPolicy``: a Robot and a policy light enough for control-loop and
hardware-runner tests (no physics, no PyBullet).
"""

from __future__ import annotations

import inspect
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dsbench import registry
from dsbench.data import DemoSet, demo_set
from dsbench.errors import DsbenchError, ModelFileError, NotFittedError
from dsbench.learner import Learner, load_model, read_model_file
from dsbench.robot import Robot, SafetyStatus, rotations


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
    registered = registered_names(cls)
    if registered:  # model files record cls.name, and load_model looks that name up
        assert cls.name in registered, (
            f"{name}.name is {cls.name!r} but it is registered as {registered[0]!r}: set name = {registered[0]!r} "
            f"in the class, or its model files cannot be loaded")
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
        if registered:
            via_registry = load_model(path)
            assert type(via_registry) is cls and np.array_equal(via_registry.predict(batch), out), \
                f"{name}: a model file loaded through the registry does not predict bit-identically"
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


def registered_names(cls) -> list[str]:
    """The names the installed plugins register ``cls`` under (empty for a class no plugin registers)."""
    reg = registry.learners()
    names = []
    for n in reg.names():
        target = reg.entry(n).target
        if isinstance(target, str) and target.split(":", 1)[0] in sys.modules:  # cls's module: resolving is free
            try:
                target = reg.get(n)
            except DsbenchError:
                continue
        if target is cls:
            names.append(n)
    return names


# -- robot-side stand-ins ---------------------------------------------------------------------------
class LinearPolicy:
    """xd = A x with ``dim_`` set: a stand-in learner for loops whose certificate is not under test."""

    def __init__(self, A):
        self.A = np.asarray(A, dtype=float)
        self.dim_ = self.A.shape[0]

    def predict(self, x):
        return np.asarray(x) @ self.A.T


class KinematicArm(Robot):
    """A Robot whose TCP follows speed_l exactly, with the arm's acceleration ramp; it can be told to
    misbehave at control cycle k.

    ``faults``: {cycle: kind}, kind one of ``protective_stop``, ``raise`` (reading the state fails),
    ``nan_state``, ``slow`` (reading the state takes ``slow_s``), ``sigterm``. ``on_wait(cycle)`` runs
    after each period. ``calls`` records ("speed_l", cycle, twist), ("stop", cycle) and ("wait", cycle).
    """

    def __init__(self, pose, *, faults=None, on_wait=None, slow_s=0.03, period=Robot.period):
        self.pose0 = np.asarray(pose, dtype=float)
        self.faults = dict(faults or {})
        self.on_wait = on_wait
        self.slow_s = slow_s
        self.period = period
        self.gripper = "open"
        self._on = False

    @property
    def connected(self):
        return self._on

    def connect(self):
        if self._on:
            return
        self._on, self.k = True, 0
        self.pose = self.pose0.copy()  # read back as given until the arm moves
        self.twist, self.target, self.acc = np.zeros(6), np.zeros(6), 1.0
        self.status = SafetyStatus.NORMAL
        self.calls = []

    def disconnect(self):
        self._on = False

    def time(self):
        return self.k * self.period

    def tcp_pose(self):
        kind = self.faults.get(self.k)
        if kind == "raise":
            raise RuntimeError("RTDE receive interface lost the connection")
        if kind == "slow":
            time.sleep(self.slow_s)
        if kind == "sigterm":
            os.kill(os.getpid(), signal.SIGTERM)
        pose = self.pose.copy()
        if kind == "nan_state":
            pose[1] = math.nan
        return pose

    def tcp_speed(self):
        return self.twist.copy()

    def joint_positions(self):
        return np.zeros(6)

    def joint_velocities(self):
        return np.zeros(6)

    def safety_status(self):
        return self.status

    def speed_l(self, xd, acceleration=0.5):
        self.calls.append(("speed_l", self.k, np.array(xd, dtype=float)))
        self.target, self.acc = np.array(xd, dtype=float), acceleration

    def servo_l(self, pose, *, lookahead_time=0.1):
        raise NotImplementedError("KinematicArm follows speed_l only")

    def stop(self, acceleration=2.0):
        self.calls.append(("stop", self.k))
        self.target, self.acc = np.zeros(6), acceleration

    def unlock_protective_stop(self):
        self.status = SafetyStatus.NORMAL

    def gripper_open(self):
        self.gripper = "open"

    def gripper_close(self):
        self.gripper = "closed"

    def wait_period(self):
        self.calls.append(("wait", self.k))
        if self.status is SafetyStatus.NORMAL:
            step = self.acc * self.period
            for part in (slice(0, 3), slice(3, 6)):
                d = self.target[part] - self.twist[part]
                n = np.linalg.norm(d)
                self.twist[part] += d if n <= step else d * step / n
        else:  # a stopped arm does not move
            self.twist[:] = 0.0
        m = rotations.pose_to_matrix(self.pose)
        m[:3, 3] += self.twist[:3] * self.period
        m[:3, :3] = rotations.rotvec_to_matrix(self.twist[3:] * self.period) @ m[:3, :3]
        self.pose = rotations.matrix_to_pose(m)
        if self.faults.get(self.k) == "protective_stop":
            self.status = SafetyStatus.PROTECTIVE_STOP
            self.twist[:] = 0.0
        self.k += 1
        if self.on_wait is not None:
            self.on_wait(self.k)


def write_toy_dataset(folder: Path, n_demos: int = 3, samples: int = 120) -> Path:
    """The conformance suite's toy demos as CSV files, one per demo (a user's own dataset)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i, d in enumerate(toy_demos(n_demos, samples)):
        np.savetxt(folder / f"demo{i}.csv", np.column_stack([d.t, d.x]), delimiter=",", header="t,x0,x1", comments="")
    return folder

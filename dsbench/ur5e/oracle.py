"""The ``oracle``: a reference policy that knows the UR5e scene, scored like any learner.

It learns nothing from the demonstrations. ``fit`` reads which task a demo set belongs to
(``ur5e/grasp[-pose]`` or ``ur5e/docking[-pose]``) and from then on drives the TCP with a DS
written for that scene: in the goal frame, with a the task's approach axis (from the goal
towards where approaches come from, :func:`dsbench.ur5e.tasks.approach`), the position
p = s a + l (s = p·a along the axis, l across it) moves as

    ṗ = −k_l l − k_a s a        (k_l = 3 k_a),    capped at ``MAX_SPEED``,

so the lateral offset dies out three times faster than the distance along the axis
(|l| ∝ s³ on the way in): the gripper comes onto the approach axis early and goes in along it,
round the handle or port-first onto the docking port. Orientation (6-D sets): ṙ = −k_r r (3-D
sets get the fixed law of :class:`dsbench.pose.PosePolicy`). The goal is the streamed one, as
for every learner: when the satellite is pushed or the target drifts, the same field carries
the TCP to where the goal is now (the control loop adds the goal's own motion), i.e. it
replans continuously. V = ½‖p‖² (+ ½‖r‖²) decreases along it: it is globally stable, but it is
not a learned policy.

It exists to prove each task solvable as posed: the benchmark's tests require it to succeed in
every start × condition of :func:`dsbench.ur5e.tasks.sweep`. Its rows in a leaderboard are a
reference, not a competitor, and it never goes on an arm: ``hardware = False`` makes the
hardware runner refuse it (``dsbench hardware run --leaderboard`` skips it, ``-m`` refuses it).
It applies to the UR5e datasets only (``only_datasets``), so ``dsbench run`` without ``-l`` leaves it
out on other data, and fitting it on any other set fails with one clear line.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from dsbench.errors import DataError
from dsbench.learner import Learner

TASK_IDS = ("ur5e/grasp", "ur5e/docking")


class Oracle(Learner):
    name = "oracle"
    certified = True
    #: a reference, not a learned policy: never selected for, nor run on, a real arm
    hardware: ClassVar[bool] = False
    oracle: ClassVar[bool] = True
    #: dataset name prefixes it applies to (default learner lists leave it out elsewhere)
    only_datasets: ClassVar[tuple] = ("ur5e/",)
    MAX_SPEED: ClassVar[float] = 0.25  # m/s
    param_docs = {
        "axial_rate": "k_a (1/s): rate at which the distance along the approach axis shrinks",
        "lateral_ratio": "k_l / k_a: how much faster the offset across the approach axis dies out",
        "rotation_rate": "k_r (1/s) of ṙ = −k_r r on the 6-D pose sets",
    }
    param_docs = {
        "axial_rate": "k_a, rate at which the distance along the approach axis dies out, 1/s",
        "lateral_ratio": "k_l / k_a: how much faster the offset across the axis dies out",
        "rotation_rate": "k_r of the orientation law ṙ = −k_r r (6-D sets), 1/s",
    }

    def __init__(self, *, axial_rate: float = 2.0, lateral_ratio: float = 3.0, rotation_rate: float = 3.0):
        self.axial_rate = axial_rate
        self.lateral_ratio = lateral_ratio
        self.rotation_rate = rotation_rate

    def fit(self, demos) -> "Oracle":
        from dsbench.ur5e.task_metrics import task_of

        task = task_of(demos)
        if task is None:
            raise DataError(f"the oracle knows only the UR5e scenes ({', '.join(TASK_IDS)} and their -pose sets); "
                            f"{getattr(demos, 'name', 'this dataset')!r} is none of them")
        if demos.dim not in (3, 6):
            raise DataError(f"the oracle drives 3-D positions or 6-D poses; {demos.name} has dimension {demos.dim}")
        self._set(TASK_IDS.index(task), demos.dim)
        return self

    def _set(self, task_id: int, dim: int) -> None:
        from dsbench.ur5e.tasks import approach

        self.task_ = TASK_IDS[int(task_id)]
        a = np.asarray(approach(self.task_), dtype=float)
        self.approach_ = a / np.linalg.norm(a)
        self.dim_ = int(dim)

    @property
    def task(self) -> str:
        return self.task_

    def predict(self, x):
        x = self.check_input(x)
        a = self.approach_
        p = x[:, :3]
        s = p @ a
        lateral = p - s[:, None] * a
        v = -self.axial_rate * (self.lateral_ratio * lateral + s[:, None] * a)
        speed = np.linalg.norm(v, axis=1)
        scale = np.minimum(1.0, self.MAX_SPEED / np.maximum(speed, 1e-12))
        v = v * scale[:, None]
        if self.dim_ == 3:
            return v
        return np.concatenate([v, -self.rotation_rate * x[:, 3:]], axis=1)

    def lyapunov(self, x):
        x = self.check_input(x)
        return 0.5 * np.einsum("ij,ij->i", x, x)

    def state_dict(self):
        return {"task": np.array([TASK_IDS.index(self.task_)], dtype=float)}

    def load_state_dict(self, state):
        task_id = int(np.asarray(state["task"]).reshape(-1)[0])
        if not 0 <= task_id < len(TASK_IDS):
            raise ValueError(f"unknown oracle task index {task_id}")
        self._pending_task = task_id

    @classmethod
    def load(cls, path) -> "Oracle":
        learner = super().load(path)
        learner._set(learner._pending_task, learner.dim_)
        del learner._pending_task
        return learner


def is_oracle(learner_or_class) -> bool:
    """True for a learner (class or instance) that must never run on hardware."""
    return bool(getattr(learner_or_class, "oracle", False)) or getattr(learner_or_class, "hardware", True) is False


def applies(learner_class, datasets) -> bool:
    """Whether a learner class belongs in a default learner list for these dataset names."""
    prefixes = getattr(learner_class, "only_datasets", None)
    if not prefixes:
        return True
    names = list(datasets or [])
    return bool(names) and all(str(n).startswith(tuple(prefixes)) for n in names)

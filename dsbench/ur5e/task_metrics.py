"""The UR5e task metrics as evaluators: a fitted learner executed in the simulator and scored.

On a ``ur5e/grasp[-pose]`` or ``ur5e/docking[-pose]`` demo set, the first of these evaluators
runs the benchmark sweep of :func:`dsbench.ur5e.tasks.sweep` (8 starts × 2 conditions, see
there) with the learner as a :class:`dsbench.pose.PosePolicy` (3-D: position DS + the fixed
orientation law; 6-D: one DS over the pose); the others read the same runs. Values are per
run; ``task_time`` lists the successful runs only. On any other dataset they give NaN.
:func:`runs` gives the sweep's :class:`~dsbench.ur5e.tasks.RunResult` objects (computed once per
evaluation), :func:`outcomes` / :func:`outcome_counts` why each run ended.
"""

from __future__ import annotations

import math
import weakref

from dsbench.evaluation import Evaluator

_RUNS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
SWEEP_STARTS = range(8)
SWEEP_CONDITIONS = None  # None: the task's own (tasks.CONDITIONS)


def task_of(demos) -> str | None:
    """The UR5e task a demo set belongs to, from its name, or None."""
    from dsbench.ur5e.tasks import TASKS

    name = str(getattr(demos, "name", ""))
    name = name[: -len("-pose")] if name.endswith("-pose") else name
    return name if name in TASKS else None


def runs(ev):
    """The sweep's RunResults for this evaluation (computed once), or None off the UR5e tasks."""
    task = task_of(ev.demos)
    if task is None:
        return None
    if ev not in _RUNS:
        from dsbench.pose import PosePolicy
        from dsbench.ur5e import tasks

        _RUNS[ev] = tasks.sweep(task, PosePolicy(ev.learner), seed=ev.seed, starts_run=SWEEP_STARTS,
                                conditions=SWEEP_CONDITIONS)
        if hasattr(ev, "details"):  # the row keeps each run's outcome and reason beside the numbers
            ev.details["runs"] = [r.as_dict() for r in _RUNS[ev]]
    return _RUNS[ev]


def outcomes(ev):
    """Per run of the sweep: {start, condition, success, outcome, reason} (``tasks.OUTCOMES``), or None off the UR5e tasks."""
    results = runs(ev)
    if results is None:
        return None
    return [{"start": r.start, "condition": r.condition, "success": bool(r.success), "outcome": r.outcome,
             "reason": r.reason} for r in results]


def outcome_counts(ev):
    """{outcome: number of runs} over the sweep (every category of ``tasks.OUTCOMES``), or None off the UR5e tasks."""
    from dsbench.ur5e.tasks import OUTCOMES

    results = runs(ev)
    if results is None:
        return None
    return {name: sum(r.outcome == name for r in results) for name in OUTCOMES}


def _per_run(get):
    def fn(ev):
        results = runs(ev)
        if results is None:
            return math.nan
        return [float(get(r)) for r in results]

    return fn


def _task_time(ev):
    results = runs(ev)
    if results is None:
        return math.nan
    return [r.time_to_success for r in results if r.success]


task_success = Evaluator(_per_run(lambda r: r.success), True, "fraction", True,
                         "UR5e sim runs that succeed (grasp: 5 mm, 3°, gripper closed; docking: 5 mm, 3° held 0.5 s)")
task_time = Evaluator(_task_time, True, "s", description="time to success of the successful sim runs")
task_pos_err = Evaluator(_per_run(lambda r: r.final_position_error * 1e3), True, "mm",
                         description="TCP distance to the true goal at the end of each sim run")
task_rot_err = Evaluator(_per_run(lambda r: math.degrees(r.final_rotation_error)), True, "deg",
                         description="TCP orientation error to the true goal at the end of each sim run")
task_path = Evaluator(_per_run(lambda r: r.path_length), True, "m", description="TCP path length of each sim run")
task_peak_speed = Evaluator(_per_run(lambda r: r.peak_speed), True, "m/s", description="peak measured TCP speed")
task_peak_acc = Evaluator(_per_run(lambda r: r.peak_acceleration), True, "m/s²",
                          description="peak measured TCP acceleration (over 10 ms)")
task_joint_viol = Evaluator(_per_run(lambda r: r.joint_violations), True, "cycles",
                            description="control cycles beyond a joint position or speed limit (must be 0)")
task_speed_viol = Evaluator(_per_run(lambda r: r.speed_violations), True, "cycles",
                            description="control cycles with the TCP above the loop's speed limits (must be 0)")

NAMES = ("task_success", "task_time", "task_pos_err", "task_rot_err", "task_path", "task_peak_speed", "task_peak_acc",
         "task_joint_viol", "task_speed_viol")

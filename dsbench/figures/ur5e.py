"""The PyBullet UR5e figures of the IL2S paper (figs 11, 13, 14, 15), from task runs of a saved model.

The model comes from the UR5e results store (``ctx.ur5e_results``, that of ``leaderboards/ur5e.toml``)
through the runner's cache; the runs are the documented ones of :mod:`dsbench.ur5e.tasks`.
"""

from __future__ import annotations

import math

import numpy as np

from dsbench.figures.context import FigureContext, Need, needs
from dsbench.figures.lasa import series
from dsbench.figures.style import DEMO_COLOUR, style


def _model_of(dataset: str):
    """@needs of a figure that runs ``ctx.robot_learner``'s model of ``dataset`` (from the UR5e store)."""
    return needs(lambda ctx: [Need(ctx.robot_learner, [dataset], store=ctx.ur5e_store)])


def _policy(ctx: FigureContext, dataset: str):
    from dsbench.pose import PosePolicy

    return PosePolicy(ctx.model(ctx.robot_learner, dataset, store=ctx.ur5e_store))


def _goal_frame(trace) -> np.ndarray:
    """TCP positions in the (possibly moving) goal frame as the loop saw it, in mm."""
    from dsbench.robot import rotations

    R = rotations.rotvec_to_matrix(trace.goal_pose[:, 3:])
    d = trace.tcp_pose[:, :3] - trace.goal_pose[:, :3]
    return 1e3 * np.einsum("nji,nj->ni", R, d)


def _errors(trace) -> tuple[np.ndarray, np.ndarray]:
    """Relative position error (mm) and rotation error (deg) between the TCP and the goal it tracks."""
    from dsbench.robot import rotations

    pos = 1e3 * np.linalg.norm(trace.tcp_pose[:, :3] - trace.goal_pose[:, :3], axis=1)
    rel = rotations.quat_mul(rotations.quat_conj(rotations.rotvec_to_quat(trace.goal_pose[:, 3:])),
                             rotations.rotvec_to_quat(trace.tcp_pose[:, 3:]))
    rot = np.degrees(np.linalg.norm(rotations.quat_to_rotvec(rel), axis=1))
    return pos, rot


def _demos_3d(ax, dataset: str) -> None:
    from dsbench.runner import load_dataset

    for i, d in enumerate(load_dataset(dataset)):
        x = 1e3 * d.x[:, :3]
        ax.plot(x[:, 0], x[:, 1], x[:, 2], color=DEMO_COLOUR, lw=1.5, label="demonstrations" if i == 0 else None)
    series(ax, "demonstrations")


@_model_of("ur5e/grasp")
def fig11(ctx: FigureContext):
    """Grasping from the eight documented starts (goal frame)."""
    from dsbench.ur5e import tasks

    policy = _policy(ctx, "ur5e/grasp")
    with style() as plt:
        fig = plt.figure(figsize=(11, 4.5))
        fig.subplots_adjust(wspace=0.45)
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        bx = fig.add_subplot(1, 2, 2)
        _demos_3d(ax, "ur5e/grasp")
        ok = 0
        for i in ctx.ur5e_starts:
            res = tasks.run("ur5e/grasp", policy, i, time_limit=ctx.time_limit)
            ok += res.success
            x = _goal_frame(res.trace)
            ax.plot(x[:, 0], x[:, 1], x[:, 2], lw=1.2, label=f"start {i}")
            series(ax, f"start {i}")
            pos, _ = _errors(res.trace)
            bx.plot(res.trace.t - res.trace.t[0], pos, lw=1.0, label=f"start {i}{'' if res.success else ' (fail)'}")
            series(bx, f"start {i}")
        ax.scatter([0], [0], [0], marker="*", color="k", s=60)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.set_title("TCP paths in the grasp frame")
        bx.set_yscale("log")
        bx.set_xlabel("time (s)")
        bx.set_ylabel("distance to the grasp pose (mm)")
        bx.axhline(tasks.SUCCESS_POSITION * 1e3, color="k", lw=0.6, ls="--")
        bx.legend(fontsize=6, ncol=2)
        bx.set_title(f"{ok}/{len(ctx.ur5e_starts)} grasps succeed")
        fig.suptitle(f"Fig. 11: {ctx.robot_learner} grasping the static satellite (PyBullet UR5e)")
        return fig


@_model_of("ur5e/grasp")
def fig13(ctx: FigureContext):
    """Grasping with the satellite displaced at t = 1 s."""
    from dsbench.ur5e import tasks

    policy = _policy(ctx, "ur5e/grasp")
    cond = tasks.Condition("perturbed", perturb_at=tasks.PERTURB_AT)
    with style() as plt:
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        for i in ctx.ur5e_starts:
            res = tasks.run("ur5e/grasp", policy, i, condition=cond, time_limit=ctx.time_limit)
            t = res.trace.t - res.trace.t[0]
            pos, rot = _errors(res.trace)
            a.plot(t, pos, lw=1.0, label=f"start {i}")
            b.plot(t, rot, lw=1.0, label=f"start {i}")
            series(a, f"start {i}")
            series(b, f"start {i}")
        for ax, label in ((a, "position error (mm)"), (b, "orientation error (°)")):
            ax.axvline(tasks.PERTURB_AT, color="k", lw=0.8, ls=":")
            ax.set_xlabel("time (s)")
            ax.set_ylabel(label)
        a.legend(fontsize=6, ncol=2)
        a.set_title("to the moving grasp pose")
        b.set_title("displacement at t = 1 s (dotted)")
        fig.suptitle(f"Fig. 13: {ctx.robot_learner} reacting to a target displaced at t = 1 s")
        return fig


def _docking(ctx, condition, start=0):
    from dsbench.ur5e import tasks

    return tasks.run("ur5e/docking", _policy(ctx, "ur5e/docking"), start, condition=condition, time_limit=ctx.time_limit)


@_model_of("ur5e/docking")
def fig14(ctx: FigureContext):
    """Docking with the drifting satellite: positions over time and the relative pose error."""
    from dsbench.ur5e import tasks

    res = _docking(ctx, tasks.Condition("clean"), ctx.ur5e_starts[0])
    t = res.trace.t - res.trace.t[0]
    with style() as plt:
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        for k, axis in enumerate("xyz"):
            line, = a.plot(t, res.trace.tcp_pose[:, k], lw=1.2, label=f"TCP {axis}")
            a.plot(t, res.trace.goal_pose[:, k], lw=1.0, ls="--", color=line.get_color(), label=f"target {axis}")
            series(a, f"TCP {axis}")
            series(a, f"target {axis}")
        a.set_xlabel("time (s)")
        a.set_ylabel("position (m, base frame)")
        a.legend(fontsize=6, ncol=3)
        a.set_title("tracking the docking pose")
        pos, rot = _errors(res.trace)
        b.semilogy(t, np.maximum(pos, 1e-3), color="tab:blue", label="position (mm)")
        b.semilogy(t, np.maximum(rot, 1e-3), color="tab:red", label="orientation (°)")
        series(b, "position error")
        series(b, "orientation error")
        b.axhline(tasks.SUCCESS_POSITION * 1e3, color="tab:blue", lw=0.6, ls=":")
        b.axhline(math.degrees(tasks.SUCCESS_ROTATION), color="tab:red", lw=0.6, ls=":")
        b.set_xlabel("time (s)")
        b.legend(fontsize=7)
        b.set_title("relative pose error" + (f" (docked at {res.time_to_success:.2f} s)" if res.success else " (not docked)"))
        fig.suptitle(f"Fig. 14: {ctx.robot_learner} docking with the moving satellite")
        return fig


@_model_of("ur5e/docking")
def fig15(ctx: FigureContext):
    """Docking under measurement noise on the 100 Hz pose stream (20% dropouts)."""
    from dsbench.ur5e import tasks

    with style() as plt:
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        for noise in ctx.noise_levels:
            res = _docking(ctx, tasks.Condition("noisy", noise=noise, dropout=0.2), ctx.ur5e_starts[0])
            t = res.trace.t - res.trace.t[0]
            pos, rot = _errors(res.trace)
            label = f"σ = {noise * 1e3:g} mm{'' if res.success else ' (not docked)'}"
            a.plot(t, pos, lw=1.0, label=label)
            b.plot(t, rot, lw=1.0, label=label)
            series(a, label)
            series(b, label)
        a.set_ylabel("position error to the streamed target (mm)")
        b.set_ylabel("orientation error (°)")
        for ax in (a, b):
            ax.set_xlabel("time (s)")
            ax.set_yscale("log")
            ax.legend(fontsize=7)
        fig.suptitle(f"Fig. 15: {ctx.robot_learner} docking under measurement noise")
        return fig


FIGURES = {"fig11": fig11, "fig13": fig13, "fig14": fig14, "fig15": fig15}

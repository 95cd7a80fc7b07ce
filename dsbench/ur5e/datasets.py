"""UR5e demonstration sets from ur_rtde-style CSV recordings (the sim's, or a real arm's).

A recording needs the ur_rtde columns ``timestamp`` and ``actual_TCP_pose_0..5``; others
(``actual_q_*``, ``target_*`` ...) are ignored. The goal pose comes, in this order, from the
``goal`` argument (a UR pose in the base frame), from ``goal_TCP_pose_0..5`` columns (written by
the simulator; they follow a moving goal), or else from the demos' mean final TCP pose: a
kinesthetic demonstration recorded in teach mode ends where the task is done.

States are expressed in the goal frame, the TCP frame at the goal at the same instant:

* position variant (3-D): p = R_goal^T (p_tcp - p_goal), in m;
* pose variant (6-D): [p, log(q_goal^-1 q_tcp)], the rotation vector of the TCP's orientation
  relative to the goal's, in rad (the tangent space at the goal orientation).

Recordings are 500 Hz; for learning every DECIMATE-th sample is kept, counted back from the last
so every demo keeps its final sample at the goal (100 Hz). Velocities are the central
differences (numpy.gradient) of the goal-frame states at the full recorded rate, then decimated
with them: more accurate than differencing the decimated samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsbench.data import DemoSet, at_sample, demo_set, finite_difference_velocity, plain
from dsbench.errors import DataError
from dsbench.files import read_csv
from dsbench.robot import rotations
from dsbench.ur5e.recording import GOAL_COLUMNS, TCP_COLUMNS

DATA_DIR = Path(__file__).resolve().parents[2] / "datasets" / "ur5e"
DECIMATE = 5


def is_recording(path) -> bool:
    """Whether a file is a CSV in ur_rtde's recording layout, told by its header (a timestamp column, no t)."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        return False
    try:
        with path.open(encoding="utf-8-sig", errors="replace") as fh:
            header = [c.strip().strip('"') for c in fh.readline().split(",")]
    except OSError:
        return False  # the reader that follows says why
    return "timestamp" in header and "t" not in header


def read_recording(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(timestamps (T,), TCP poses (T, 6), goal poses (T, 6) or None) from one CSV."""
    return _read_recording(path)[:3]


def _read_recording(path):
    """read_recording's arrays and each row's file line (for messages)."""
    import pandas as pd

    path = Path(path)
    df = read_csv(path)
    lines = df.index.to_numpy()
    missing = [c for c in ["timestamp", *TCP_COLUMNS] if c not in df.columns]
    if missing:
        raise DataError(f"{path}: missing column {missing[0]!r} (a ur_rtde recording has timestamp and "
                        "actual_TCP_pose_0..5)")
    present = [c for c in GOAL_COLUMNS if c in df.columns]
    if present and len(present) != 6:
        raise DataError(f"{path}: has {len(present)} of the 6 goal_TCP_pose_* columns; give all or none")

    def numeric(cols):
        try:
            return df[cols].to_numpy(dtype=float)
        except ValueError:
            for c in cols:
                bad = pd.to_numeric(df[c], errors="coerce").isna() & df[c].notna()
                if bad.any():
                    row = int(np.argmax(bad.to_numpy()))
                    raise DataError(f"{path}: {at_sample(row, lines)}, column {c!r}: "
                                    f"not a number ({str(df[c].iloc[row])!r})") from None
            raise

    t = numeric(["timestamp"])[:, 0]
    tcp = numeric(TCP_COLUMNS)
    goal = numeric(GOAL_COLUMNS) if present else None
    for name, arr in (("timestamp", t), ("actual_TCP_pose", tcp), ("goal_TCP_pose", goal)):
        if arr is not None and not np.all(np.isfinite(arr)):
            row = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise DataError(f"{path}: {at_sample(row, lines)}, {name}: missing or non-finite value")
    return t, tcp, goal, lines


def to_goal_frame(tcp: np.ndarray, goal: np.ndarray, *, pose: bool) -> np.ndarray:
    """TCP poses (T, 6) seen from goal poses (T, 6) (both UR convention, base frame): (T, 3) or (T, 6)."""
    rg = rotations.rotvec_to_matrix(goal[:, 3:])
    x = np.einsum("tji,tj->ti", rg, tcp[:, :3] - goal[:, :3])
    if not pose:
        return x
    r = rotations.relative_rotvec(rotations.rotvec_to_quat(goal[:, 3:]), rotations.rotvec_to_quat(tcp[:, 3:]))
    return np.concatenate([x, r], axis=1)


def mean_pose(poses: np.ndarray) -> np.ndarray:
    """Mean position and chordal mean orientation (quaternions sign-aligned, averaged, normalised)."""
    q = rotations.rotvec_to_quat(poses[:, 3:])
    q = np.where((q @ q[0])[:, None] < 0, -q, q)
    mean_q = q.mean(axis=0)
    return np.concatenate([poses[:, :3].mean(axis=0), rotations.quat_to_rotvec(mean_q / np.linalg.norm(mean_q))])


def recording_files(path) -> list[Path]:
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".csv")
        if not files:
            raise DataError(f"{path}: folder holds no .csv recordings")
        return files
    if not path.is_file():
        raise DataError(f"{path}: no such file or folder")
    return [path]


def load_recordings(path, *, name: str | None = None, pose: bool = False, goal=None, decimate: int = DECIMATE,
                    meta: dict | None = None) -> DemoSet:
    """A DemoSet in the goal frame from a ur_rtde CSV recording or a folder of them (one demo per file)."""
    if decimate < 1:
        raise DataError(f"decimate must be at least 1, got {decimate}")
    files = recording_files(path)
    tables = [_read_recording(f) for f in files]
    if goal is not None:
        goal = np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (6,):
            raise DataError(f"{path}: goal must be a UR pose of 6 values (x, y, z, rx, ry, rz), got {goal.size}")
    elif any(g is None for _, _, g, _ in tables):
        goal = mean_pose(np.array([tcp[-1] for _, tcp, _, _ in tables]))
    raw = []
    for f, (t, tcp, g, lines) in zip(files, tables):
        if len(t) < 2:
            raise DataError(f"{f}: has {len(t)} row(s); a recording needs at least 2")
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            i = int(back[0]) + 1
            raise DataError(f"{f}: timestamps must increase strictly; {at_sample(i, lines)} has "
                            f"{plain(t[i])} after {plain(t[i - 1])}")
        g = np.broadcast_to(goal, tcp.shape) if goal is not None else g
        with np.errstate(over="ignore", invalid="ignore"):  # make_demo names a non-finite state
            x = to_goal_frame(tcp, g, pose=pose)
        xd = finite_difference_velocity(t, x)  # at the full rate, then decimated with the states
        keep = np.arange(len(t) - 1, -1, -decimate)[::-1]
        raw.append((t[keep] - t[keep[0]], x[keep], xd[keep], str(f), lines[keep]))
    dim = 6 if pose else 3
    info = {"frame": "goal (the TCP frame at the goal pose, at each instant)",
            "state": "position (m), rotation vector log(q_goal^-1 q) (rad)" if pose else "position (m)",
            "decimate": decimate, **(meta or {})}
    coord_units = ("m",) * 3 + ("rad",) * 3 if pose else ()
    return demo_set(name or str(path), raw, goal=np.zeros(dim), units=("m", "s"), source=str(path), meta=info,
                    coord_units=coord_units)


TASK_DIRS = {"ur5e/grasp": "grasp", "ur5e/docking": "docking"}


def load_task(task: str, *, pose: bool) -> DemoSet:
    folder = DATA_DIR / TASK_DIRS[task]
    if not folder.is_dir():
        raise DataError(f"{folder}: the shipped UR5e recordings are missing (they live in the source tree "
                        f"under datasets/ur5e/; regenerate with `dsbench record --task {task} --out {folder}`)")
    name = f"{task}-pose" if pose else task
    return load_recordings(folder, name=name, pose=pose,
                           meta={"robot": "UR5e, PyBullet simulation (scripted demonstrator)", "rate_hz": 100,
                                 "raw_rate_hz": 500, "card": str(folder / "README.md")})


def grasp() -> DemoSet:
    """UR5e grasping a static satellite's handle, TCP position in the goal frame (m, s; 3-D)."""
    return load_task("ur5e/grasp", pose=False)


def docking() -> DemoSet:
    """UR5e docking a held satellite to a drifting one, TCP position in the goal frame (m, s; 3-D)."""
    return load_task("ur5e/docking", pose=False)


def grasp_pose() -> DemoSet:
    """ur5e/grasp with orientation: position (m) and rotation vector to the goal orientation (rad); 6-D."""
    return load_task("ur5e/grasp", pose=True)


def docking_pose() -> DemoSet:
    """ur5e/docking with orientation: position (m) and rotation vector to the goal orientation (rad); 6-D."""
    return load_task("ur5e/docking", pose=True)

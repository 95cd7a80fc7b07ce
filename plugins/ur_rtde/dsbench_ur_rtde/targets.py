"""Target sources: where the goal pose comes from, polled by the control loop each period.

Every source has ``poll(t) -> (stamp, 4x4 pose) | None`` with ``t`` and ``stamp`` on the robot's
clock (the loop's contract, as :class:`dsbench.ur5e.scenes.PoseStream`). The pose is the TCP's
goal in the robot base frame.

* :class:`StaticTarget` (``static:x,y,z,rx,ry,rz``): a fixed goal, fresh every period.
* :class:`UDPTarget` (``udp:PORT`` or ``udp:HOST:PORT``): poses streamed by a motion-capture
  bridge, bound to 127.0.0.1 unless a host is given. One UTF-8 JSON object per datagram
  (at most 1024 bytes)::

      {"frame": 1234, "t": 1718000000.125, "pose": [x, y, z, rx, ry, rz]}

  ``frame`` an integer that increases by at least 1 per sample, ``t`` the capture time in s on
  the sender's clock (Unix time if the sender's clock is synchronised with this machine's: then
  the logged latency is absolute), ``pose`` the tracked body in the robot base frame (m, rotation
  vector in rad, UR convention). Anything else (not JSON, wrong fields, non-increasing frame or
  time, a pose repeated bit for bit: a frozen tracker) is rejected and counted. Capture times are
  mapped onto the robot clock by the smallest observed (receive - capture) offset, so jitter in
  the network does not reach the goal estimator's time steps.
* :class:`ReplayTarget` (``log:FILE``): the goal poses of an earlier run log, replayed on their
  timestamps (a run on the arm replayed on the sim).
* the sim's moving satellite (``sim:docking``, ``sim:grasp``): :class:`dsbench.control.target.GoalStream`
  over the scene's 100 Hz :class:`~dsbench.ur5e.scenes.PoseStream`; built by the session.

:class:`GuardedTarget` wraps any of them for the envelope (NaN, outliers, box, freshness).
"""

from __future__ import annotations

import json
import math
import socket
import time as _time
from pathlib import Path

import numpy as np

from dsbench.control.target import GoalStream
from dsbench.errors import DsbenchError
from dsbench.robot import rotations

MAX_PACKET = 1024
LOOPBACK = "127.0.0.1"


def packet(frame: int, t: float, pose) -> bytes:
    """One datagram of the UDP format."""
    return json.dumps({"frame": int(frame), "t": float(t), "pose": [float(v) for v in pose]}).encode()


def parse_pose(text: str, what: str) -> np.ndarray:
    try:
        v = np.array([float(s) for s in text.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise DsbenchError(f"{what} {text!r} must be six finite numbers x,y,z,rx,ry,rz (m, rad; UR pose)")
    return v


class StaticTarget:
    def __init__(self, pose):
        self.matrix = rotations.pose_to_matrix(np.asarray(pose, dtype=float))

    def poll(self, t: float):
        return (float(t), self.matrix)


class UDPTarget:
    """Poses from UDP datagrams (format in the module docstring), read without blocking."""

    def __init__(self, port: int, host: str = LOOPBACK, *, wall_clock=_time.time):
        self.host = host
        self.wall_clock = wall_clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except (OSError, OverflowError, ValueError) as exc:
            self.sock.close()
            raise DsbenchError(f"cannot listen for target poses on udp {host}:{port} ({exc})") from None
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self._frame = None
        self._t = None
        self._pose = None
        self._offset = math.inf
        self._latest = None
        self._rejects: list[str] = []
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.latencies: list[float] = []
        self.stamps: list[float] = []

    def close(self) -> None:
        self.sock.close()

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self._rejects.append(reason)

    def drain_rejects(self) -> list[str]:
        out, self._rejects = self._rejects, []
        return out

    def _parse(self, data: bytes):
        if len(data) > MAX_PACKET:
            return "packet too large"
        try:
            msg = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            return "not JSON"
        if not isinstance(msg, dict) or set(msg) != {"frame", "t", "pose"}:
            return "not an object with exactly frame, t, pose"
        frame, t, pose = msg["frame"], msg["t"], msg["pose"]
        if not isinstance(frame, int) or isinstance(frame, bool) or frame < 0:
            return "frame is not a non-negative integer"
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
            return "t is not a finite number"
        if (not isinstance(pose, list) or len(pose) != 6
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pose)):
            return "pose is not a list of 6 numbers"
        if not all(math.isfinite(v) for v in pose):
            return "pose is not finite"
        if self._frame is not None and (frame <= self._frame or t <= self._t):
            return "frame or time not increasing"
        if self._pose is not None and pose == self._pose:
            return "pose repeated exactly (frozen tracker)"
        return frame, float(t), pose

    def poll(self, t: float):
        for _ in range(64):  # bounded: a flood cannot stall the control period
            try:
                data = self.sock.recv(MAX_PACKET + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._reject("socket error")
                break
            got = self._parse(data)
            if isinstance(got, str):
                self._reject(got)
                continue
            frame, ts, pose = got
            self._frame, self._t, self._pose = frame, ts, pose
            self._offset = min(self._offset, t - ts)
            stamp = ts + self._offset
            if self._latest is not None and stamp <= self._latest[0]:
                stamp = self._latest[0] + 1e-6  # the offset just shrank: keep stamps increasing
            self.accepted += 1
            self.latencies.append(self.wall_clock() - ts)
            self.stamps.append(ts)
            self._latest = (stamp, rotations.pose_to_matrix(np.array(pose, dtype=float)))
        return self._latest

    def stats(self) -> dict:
        """Stream rate (Hz, from the capture times), latency (s, receive wall time - capture time) and rejections."""
        out = {"accepted": self.accepted, "rejected": dict(self.rejected)}
        if len(self.stamps) > 1:
            out["rate_hz"] = (len(self.stamps) - 1) / (self.stamps[-1] - self.stamps[0])
        if self.latencies:
            lat = np.asarray(self.latencies)
            out["latency_mean_s"] = float(lat.mean())
            out["latency_max_s"] = float(lat.max())
        return out


class ReplayTarget:
    """The goal poses of a run log (or any recording with goal_TCP_pose_* columns), replayed from its first stamp."""

    def __init__(self, path):
        from dsbench.ur5e.datasets import read_recording

        t, _, goal = read_recording(Path(path))
        if goal is None:
            raise DsbenchError(f"{path}: has no goal_TCP_pose_* columns to replay")
        self.t = t - t[0]
        self.goals = goal
        self.t0 = None
        self._i = -1
        self._latest = None

    def poll(self, t: float):
        if self.t0 is None:
            self.t0 = t
        i = int(np.searchsorted(self.t, t - self.t0, side="right")) - 1
        if i > self._i:
            self._i = i
            self._latest = (self.t0 + self.t[i], rotations.pose_to_matrix(self.goals[i]))
        return self._latest


class Offset(GoalStream):
    """A tracked body's pose composed with the TCP goal in its frame (the docking port, a grasp handle):
    the sim tasks' goal stream, with the offset given as a UR pose."""

    def __init__(self, source, offset_pose):
        super().__init__(source, rotations.pose_to_matrix(np.asarray(offset_pose, dtype=float)))

    def __getattr__(self, name):  # stats(), drain_rejects(), close() of the wrapped source
        if name == "stream":  # not set yet: no recursion
            raise AttributeError(name)
        return getattr(self.stream, name)


def _rotation_angle(Ra, Rb) -> float:
    cos = (float(np.sum(Ra * Rb)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


class GuardedTarget:
    """A source seen through the envelope: only finite, consistent, in-box samples reach the loop.

    Rejections and acceptances go to the :class:`~dsbench_ur_rtde.envelope.TargetHealth` and the
    event sink; a jump beyond ``max_jump`` / ``max_jump_rotation`` from the last accepted sample
    is an outlier unless ``confirm_samples`` consecutive samples agree on the new place (the
    target was moved: accepted, the goal estimator restarts there).
    """

    def __init__(self, source, env, health, events):
        self.source = source
        self.env = env
        self.health = health
        self.events = events
        self._seen = None
        self._out = None
        self._candidates: list[np.ndarray] = []
        self.age_at_poll = math.inf

    def _jump(self, a, b) -> bool:
        d = a[:3, 3] - b[:3, 3]
        return math.sqrt(float(d @ d)) > self.env.max_jump or _rotation_angle(a[:3, :3], b[:3, :3]) > self.env.max_jump_rotation

    def _reject(self, t, name, detail):
        self.health.reject(t, f"{name}: {detail}")
        self.events(t, name, detail)

    def _check(self, t, stamp, m) -> bool:
        m = np.asarray(m, dtype=float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)) or not math.isfinite(stamp):
            self._reject(t, "nan_target", "target sample is not a finite 4x4 pose")
            return False
        R = m[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            self._reject(t, "bad_target", "target orientation is not a rotation")
            return False
        if self._out is not None and stamp <= self._out[0]:
            self._reject(t, "bad_target", "target stamp not increasing")
            return False
        if not self.env.workspace.contains(m[:3, 3], self.env.margin):
            self._reject(t, "target_outside", f"goal at {np.round(m[:3, 3], 4).tolist()} m is outside the workspace "
                                              "box")
            self._candidates = []
            return False
        if self._out is not None and self._jump(m, self._out[1]):
            if self._candidates and self._jump(m, self._candidates[-1]):
                self._candidates = []
            self._candidates.append(m)
            if len(self._candidates) < self.env.confirm_samples:
                self._reject(t, "outlier", f"target jumped {np.linalg.norm(m[:3, 3] - self._out[1][:3, 3]):.3f} m")
                return False
            self.events(t, "target_moved", f"{len(self._candidates)} consistent samples at the new place")
        self._candidates = []
        return True

    def poll(self, t: float):
        drain = getattr(self.source, "drain_rejects", None)
        for reason in drain() if drain is not None else ():
            self._reject(t, "bad_packet", reason)
        got = self.source.poll(t)
        if got is not None and got is not self._seen and (self._seen is None or got[0] != self._seen[0]):
            self._seen = got
            stamp, m = got
            if self._check(t, float(stamp), m):
                self._out = (float(stamp), np.array(m, dtype=float))
                self.health.accept(min(float(stamp), t))
        self.age_at_poll = t - self._out[0] if self._out is not None else math.inf
        return self._out

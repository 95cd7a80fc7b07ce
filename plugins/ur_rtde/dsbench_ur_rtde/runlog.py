"""The run log: one CSV row per control cycle, written whatever way the run ends.

Columns: those of :data:`dsbench.control.loop.COLUMNS` (``timestamp`` from 0 s, ``actual_q_*``,
``actual_qd_*``, ``actual_TCP_pose_*`` the measured pose, ``actual_TCP_speed_*``,
``goal_TCP_pose_*`` the goal estimate the command used, ``command_TCP_speed_*`` the twist after
the envelope), then ``target_age`` (s since the last accepted target sample), ``hold`` (1 while
the envelope holds), ``sent`` (1 when the twist went to the arm; 0 in a dry run or when the
cycle ended in a stop) and ``events`` (the safety events of that cycle, ``;``-separated).
It loads with :func:`dsbench.ur5e.datasets.load_recordings` like a recording, and replays as a
target with ``--target log:FILE``.

Rows are kept in memory (formatting CSV inside a 2 ms period would cost overruns) and written
atomically when the run ends, on every exit path the session handles.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dsbench.control.loop import COLUMNS
from dsbench.control.safety import SafetyHook
from dsbench.robot import rotations

EXTRA = ["target_age", "hold", "sent", "events"]
N = len(COLUMNS)


class RunLog:
    """Fed by two hooks around the envelope (:meth:`begin_hook`, :meth:`end_hook`) and by the events."""

    def __init__(self, capacity: int = 4096):
        self.data = np.zeros((capacity, N + 3))
        self.events: dict[int, list[str]] = {}
        self.k = -1
        self.guard_target = None

    def __len__(self) -> int:
        return self.k + 1

    def on_event(self, name: str) -> None:
        self.events.setdefault(max(self.k, 0), []).append(name)

    def on_sent(self, command) -> None:
        if self.k >= 0:
            self.data[self.k, N + 2] = 1.0

    def begin_hook(self):
        log = self

        class Begin(SafetyHook):
            def __call__(self, cycle, command):
                log.k += 1
                if log.k >= len(log.data):
                    log.data = np.concatenate([log.data, np.zeros_like(log.data)])
                row = log.data[log.k]
                row[0] = cycle.t
                row[1:7], row[7:13], row[13:19], row[19:25] = cycle.q, cycle.qd, cycle.pose, cycle.tcp_speed
                row[25:] = 0.0
                row[N] = cycle.target_age if math.isfinite(cycle.target_age) else -1.0
                return command

        return Begin()

    def end_hook(self, holding):
        log = self

        class End(SafetyHook):
            def __call__(self, cycle, command):
                row = log.data[log.k]
                row[25:28] = cycle.goal_p
                row[28:31] = rotations.matrix_to_rotvec(cycle.goal_R)
                row[31:37] = command
                row[N + 1] = 1.0 if holding() else 0.0
                return command

        return End()

    def write_csv(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = self.data[: len(self)]
        t0 = rows[0, 0] if len(rows) else 0.0
        lines = [",".join(COLUMNS + EXTRA)]
        for k, row in enumerate(rows):
            values = ",".join(f"{v:.6f}" for v in row[1:N]).replace("-0.000000", "0.000000")
            lines.append(f"{row[0] - t0:.4f},{values},{row[N]:.4f},{int(row[N + 1])},{int(row[N + 2])},"
                         f"{';'.join(self.events.get(k, []))}")
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text("\n".join(lines) + "\n")
        tmp.replace(path)
        return path

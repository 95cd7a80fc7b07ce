"""Jobs run one by one in this process: no isolation and no timeout, for tests and debugging."""

from __future__ import annotations

import time
from dataclasses import asdict

from dsbench.executors.warm import warm_up_learner
from dsbench.worker import execute


class InlineExecutor:
    name = "inline"
    capacity = 1

    def __init__(self):
        self._done: list = []

    def busy(self) -> int:
        return len(self._done)

    def submit(self, job, timeout: float) -> None:
        warm_up_learner(job.learner)
        t0 = time.monotonic()
        result = execute(asdict(job))  # reports this process's numerics: the driver fails a job of another mode
        self._done.append((job, result, time.monotonic() - t0))

    def wait(self, seconds: float):
        done, self._done = self._done, []
        return done

    def close(self) -> None:
        self._done.clear()

"""Worker processes on this machine: each reused across jobs, killed and replaced on a timeout."""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import threading
import time
from dataclasses import asdict

from dsbench import numerics
from dsbench.errors import DsbenchError
from dsbench.executors.warm import warm_up_learner
from dsbench.worker import execute, warm_up

STARTUP_TIMEOUT = 300.0  # imports and numba compilation of a fresh worker, not charged to a job


def _serve(conn) -> None:
    _exit_with_parent()
    try:
        warm_up()
        conn.send("ready")
        while True:
            job = conn.recv()
            if job is None:
                return
            warm_up_learner(job["learner"])
            conn.send(execute(job))
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the driver is gone: no one to report to
        return


def _exit_with_parent(every: float = 1.0) -> None:
    """Leave, quietly, once the driver is gone. A driver killed without cleanup (SIGKILL, or SIGTERM, which
    skips the daemon processes' teardown) leaves its workers running their job to the end, up to the timeout,
    and then dying of a broken pipe with a traceback; the orphan is re-parented, so a change of parent says so."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every)
        os._exit(0)

    threading.Thread(target=watch, name="dsbench-parent-watch", daemon=True).start()


class _Worker:
    def __init__(self, ctx, threads: int, mode: str = "native"):
        self.conn, child = ctx.Pipe()
        # a spawned process starts with the driver's environment as it is at start(): set what the worker needs
        # there for that moment, and put the driver's back after
        setting, unsetting = numerics.worker_environment(mode)
        for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # share the cores between workers unless the user chose
            if k not in os.environ:
                setting[k] = str(threads)
        saved = {k: os.environ.get(k) for k in [*setting, *unsetting]}
        os.environ.update(setting)
        for k in unsetting:
            os.environ.pop(k, None)
        try:
            self.proc = ctx.Process(target=_serve, args=(child,), daemon=True)
            self.proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        self.job = None
        self.started = 0.0
        self.timeout = 0.0

    def wait_ready(self) -> None:
        if not self.conn.poll(STARTUP_TIMEOUT):
            self.kill()
            raise DsbenchError(f"a worker process did not start within {STARTUP_TIMEOUT:g} s")
        try:
            self.conn.recv()
        except EOFError:
            raise DsbenchError(f"a worker process died while starting (exit code {self.proc.exitcode})") from None

    def submit(self, job, timeout: float) -> None:
        self.job, self.started, self.timeout = job, time.monotonic(), timeout
        self.conn.send(asdict(job))

    def kill(self) -> None:
        self.proc.kill()
        self.proc.join(5)
        self.conn.close()

    def close(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()
        self.conn.close()


class LocalExecutor:
    name = "local"

    def __init__(self, workers: int = 1):
        self.capacity = max(1, int(workers))
        self._ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch threads or plugin state
        self._threads = max(1, (os.cpu_count() or 1) // self.capacity)
        self._pool: list[_Worker] = []
        self._queue: list = []
        self._numerics: str | None = None  # the mode of its workers, the first job's (one per run: make_jobs)

    def busy(self) -> int:
        return sum(w.job is not None for w in self._pool) + len(self._queue)

    def submit(self, job, timeout: float) -> None:
        self._numerics = self._numerics or job.numerics
        if job.numerics != self._numerics:
            raise ValueError(f"this executor's workers run {self._numerics} numerics, not {job.numerics}")
        self._queue.append((job, timeout))

    def _dispatch(self) -> None:
        for worker in self._pool:
            if worker.job is None and self._queue:
                worker.submit(*self._queue.pop(0))
        fresh = [_Worker(self._ctx, self._threads, self._numerics or "native") for _ in range(min(len(self._queue), self.capacity - len(self._pool)))]
        for worker in fresh:  # started together, so they warm up in parallel
            self._pool.append(worker)
        for worker in fresh:
            worker.wait_ready()
            worker.submit(*self._queue.pop(0))

    def wait(self, seconds: float):
        self._dispatch()
        busy = [w for w in self._pool if w.job is not None]
        ready = mp.connection.wait([w.conn for w in busy], timeout=seconds) if busy else []
        done = []
        for worker in busy:
            job, elapsed = worker.job, time.monotonic() - worker.started
            if worker.conn in ready:
                try:
                    result = worker.conn.recv()
                except (EOFError, OSError):  # died without a word: killed, segfault, out of memory
                    worker.proc.join(5)
                    result = {"status": "lost", "error": f"worker exited with code {worker.proc.exitcode} before reporting"}
                    worker.kill()
                    self._pool.remove(worker)
                worker.job = None
                done.append((job, result, elapsed))
            elif elapsed > worker.timeout:
                worker.kill()
                self._pool.remove(worker)
                done.append((job, {"status": "failed", "error": f"timeout: no result after {worker.timeout:g} s"}, elapsed))
        return done

    def close(self) -> None:
        for worker in self._pool:
            if worker.job is None:
                worker.close()
            else:
                worker.kill()
        self._pool.clear()

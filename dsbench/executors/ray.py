"""Jobs as Ray tasks, on a local Ray instance or an existing cluster (``--address``).

Each task declares its resources (CPUs, optionally memory) so Ray's scheduler packs them; the
driver keeps at most ``max_in_flight`` tasks submitted, so a task's clock starts about when it
does, and cancels (force-kills) a task past its timeout. The model file comes back in the result:
workers need no shared disk, only the same dsbench and plugins installed.
"""

from __future__ import annotations

import time
from dataclasses import asdict

from dsbench import numerics, provenance
from dsbench.errors import DsbenchError
from dsbench.executors.warm import warm_up_learner
from dsbench.worker import execute, warm_up


def _remote_execute(job: dict) -> dict:
    warm_up()
    warm_up_learner(job["learner"])
    result = execute(job)
    result["machine"] = provenance.machine()
    return result


class RayExecutor:
    name = "ray"

    def __init__(self, *, address: str | None = None, max_in_flight: int | None = None, cpus_per_job: float = 1.0,
                 memory_per_job_gb: float | None = None, init_kwargs: dict | None = None):
        try:
            import ray
        except ImportError:
            raise DsbenchError("the ray executor needs Ray: pip install 'dsbench[ray]'") from None
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs = {"address": address, "include_dashboard": False, "log_to_driver": False, **(init_kwargs or {})}
            try:
                ray.init(**kwargs)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise DsbenchError(f"cannot reach Ray at {address or 'a new local instance'}: {exc}") from None
        cluster_cpus = ray.cluster_resources().get("CPU", 1)
        self.capacity = max(1, int(max_in_flight or cluster_cpus // max(cpus_per_job, 1e-9)))
        options = {"num_cpus": cpus_per_job, "max_retries": 0}  # the driver decides what is rerun
        if memory_per_job_gb:
            options["memory"] = int(memory_per_job_gb * 2**30)
        self._task = ray.remote(_remote_execute).options(**options)
        self._running: dict = {}  # ObjectRef -> (job, started, timeout)

    def busy(self) -> int:
        return len(self._running)

    def submit(self, job, timeout: float) -> None:
        # a task of portable numerics runs in a worker Ray starts with the pins in its environment
        pinned = {"runtime_env": {"env_vars": numerics.environment(job.numerics)}} if job.numerics != "native" else None
        task = self._task.options(**pinned) if pinned else self._task
        ref = task.remote(asdict(job))
        self._running[ref] = (job, time.monotonic(), timeout)

    def wait(self, seconds: float):
        ray = self._ray
        if not self._running:
            time.sleep(min(seconds, 0.05))
            return []
        ready, _ = ray.wait(list(self._running), num_returns=len(self._running), timeout=seconds)
        done = []
        for ref in ready:
            job, started, _ = self._running.pop(ref)
            try:
                result = ray.get(ref)
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.LocalRayletDiedError, ray.exceptions.TaskCancelledError) as exc:
                result = {"status": "lost", "error": f"{type(exc).__name__}: Ray worker lost"}
            except ray.exceptions.RayError as exc:
                result = {"status": "lost", "error": f"{type(exc).__name__}: {str(exc).splitlines()[0]}"}
            done.append((job, result, time.monotonic() - started))
        now = time.monotonic()
        for ref, (job, started, timeout) in list(self._running.items()):
            if now - started > timeout:
                ray.cancel(ref, force=True)
                del self._running[ref]
                done.append((job, {"status": "failed", "error": f"timeout: no result after {timeout:g} s"}, now - started))
        return done

    def close(self) -> None:
        for ref in list(self._running):
            self._ray.cancel(ref, force=True)
        self._running.clear()
        if self._owns:
            self._ray.shutdown()

"""Executors run jobs and hand back results; the driver (dsbench.runner) does everything else.

Interface: ``name``, ``capacity`` (jobs in flight), ``submit(job, timeout)``, ``busy()``,
``wait(seconds) -> [(job, result, duration_s)]`` and ``close()``. A result's status is ``ok``,
``failed`` (the learner raised, or the job passed its timeout) or ``lost`` (the worker died).
"""

from dsbench.errors import DsbenchError


def make_executor(name: str, *, workers: int | None = None, address: str | None = None, cpus_per_job: float = 1.0,
                  memory_per_job_gb: float | None = None):
    if name == "local":
        from dsbench.executors.local import LocalExecutor

        return LocalExecutor(workers=workers or 1)
    if name == "inline":
        from dsbench.executors.inline import InlineExecutor

        return InlineExecutor()
    if name == "ray":
        from dsbench.executors.ray import RayExecutor

        return RayExecutor(address=address, max_in_flight=workers, cpus_per_job=cpus_per_job,
                           memory_per_job_gb=memory_per_job_gb)
    raise DsbenchError(f"unknown executor {name!r} (use local, ray or inline)")

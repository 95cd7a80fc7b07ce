"""Executors run jobs and hand back results; the driver (dsbench.runner) does everything else.

Interface: ``name``, ``capacity`` (jobs in flight), ``submit(job, timeout)``, ``busy()``,
``wait(seconds) -> [(job, result, duration_s)]`` and ``close()``. A result's status is ``ok``,
``failed`` (the learner raised, or the job passed its timeout) or ``lost`` (the worker died).
"""

from dsbench import registry
from dsbench.errors import DsbenchError

_warm: set[str] = set()  # the learners whose one-off costs this process has paid


def warm_up_learner(name: str) -> None:
    """Pay a learner's one-off costs per process (its optional ``warm_up`` classmethod: IL2S's torch
    imports) once, before the process times its first fit of that learner, as ``dsbench bench`` does:
    otherwise each worker's first job of a learner carries them in its ``fit_s``."""
    if name in _warm:
        return
    _warm.add(name)
    try:
        getattr(registry.learners().get(name), "warm_up", lambda: None)()
    except Exception:  # an unknown learner or a failing warm-up: the job itself reports the error
        pass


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

"""A learner's one-off costs per process (heavy imports, compilation), paid before its first fit is timed."""

from __future__ import annotations

from dsbench import registry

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

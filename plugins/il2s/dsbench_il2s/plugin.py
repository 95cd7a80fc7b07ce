"""Registers the ``il2s`` learner; the class is named lazily so listing plugins never imports torch."""

from dsbench.hookspecs import hookimpl


@hookimpl
def register_learners(register):
    register("il2s", "dsbench_il2s.learner:IL2S")

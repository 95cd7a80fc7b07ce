"""Registers the ``clf_gmr`` learner; the class is named lazily so listing plugins never imports torch."""

from dsbench.hookspecs import hookimpl


@hookimpl
def register_learners(register):
    register("clf_gmr", "dsbench_clf_gmr.learner:CLFGMR")

from dsbench.hookspecs import hookimpl


@hookimpl
def register_learners(register):
    register("seds", "dsbench_seds.learner:SEDS")

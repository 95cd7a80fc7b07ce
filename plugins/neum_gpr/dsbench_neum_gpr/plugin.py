from dsbench.hookspecs import hookimpl


@hookimpl
def register_learners(register):
    # a lazy string, so that listing plugins never imports torch or gpytorch
    register("neum_gpr", "dsbench_neum_gpr.learner:NeumGPR")

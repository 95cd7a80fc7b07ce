from dsbench.hookspecs import hookimpl


@hookimpl
def register_learners(register):
    register("linear", "dsbench.baseline:LinearDS")

from dsbench.evaluation import EVALUATORS
from dsbench.hookspecs import hookimpl


@hookimpl
def register_evaluators(register):
    for name, evaluator in EVALUATORS.items():
        register(name, evaluator)

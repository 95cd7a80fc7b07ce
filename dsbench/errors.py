"""Errors a user can act on. The CLI prints them as one line and exits with status 2."""


class DsbenchError(Exception):
    """Bad input or configuration: the message says what, where and how to fix it."""


class DataError(DsbenchError):
    """A demonstration file or set that fails validation."""


class UnknownNameError(DsbenchError):
    """A learner, dataset, evaluator or runner name that no plugin registers."""


class ModelFileError(DsbenchError):
    """A model file that cannot be read safely."""


class NotFittedError(DsbenchError):
    """predict/lyapunov/save called before fit."""


class PluginError(DsbenchError):
    """A plugin that registers something unusable (a learner that is not a Learner, a target that fails to import)."""

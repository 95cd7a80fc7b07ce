"""dsbench: compare learned, provably stable dynamical-system motion policies."""

__version__ = "0.2.0"

# DSBENCH_NUMERICS=portable: the numeric libraries' switches go into the environment before any of them loads
from dsbench import numerics as _numerics  # noqa: E402

_numerics.apply_requested()

from dsbench.data import Demo, DemoSet  # noqa: E402
from dsbench.errors import DsbenchError  # noqa: E402
from dsbench.learner import Learner, load_model  # noqa: E402

__all__ = ["Demo", "DemoSet", "DsbenchError", "Learner", "load_model", "__version__"]

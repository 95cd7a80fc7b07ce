"""The hooks a dsbench plugin can implement. Each receives a callback and calls it once per item.

Names are ids, namespaced where useful (``lasa/GShape``, ``ur5e/grasp``). An object may be given
as a lazy ``"module:attribute"`` string so that heavy imports happen only when it is used.
"""

import pluggy

hookspec = pluggy.HookspecMarker("dsbench")
hookimpl = pluggy.HookimplMarker("dsbench")


@hookspec
def register_learners(register):
    """Register learner classes: ``register("il2s", IL2S)`` or ``register("il2s", "pkg.mod:IL2S")``."""


@hookspec
def register_datasets(register):
    """Register datasets: ``register(name, loader)`` (loader() -> DemoSet) or a group ``register(name, [names])``."""


@hookspec
def register_evaluators(register):
    """Register evaluators: ``register(name, Evaluator(...))``."""


@hookspec
def register_runners(register):
    """Register robot backends and hardware runners: ``register(name, factory)``."""


@hookspec
def register_commands(cli):
    """Add CLI sub-commands; ``cli`` is the argparse sub-parsers object of ``dsbench``."""

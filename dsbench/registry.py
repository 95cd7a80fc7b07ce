"""Name -> object registries filled from the plugin hooks, with lazy ``module:attr`` resolution."""

from __future__ import annotations

import difflib
import importlib
import sys
from dataclasses import dataclass
from typing import Any

import pluggy

from dsbench import plugins
from dsbench.errors import PluginError, UnknownNameError

KINDS = ("learners", "datasets", "evaluators", "runners")


def _learner_problem(obj: Any) -> str | None:
    """Why ``obj`` cannot be registered as a learner, or None when it can."""
    # A Learner subclass has imported dsbench.learner already; looking it up instead of importing it
    # keeps this module below dsbench.learner, whose load_model uses the registry.
    learner_module = sys.modules.get("dsbench.learner")
    if isinstance(obj, type) and learner_module is not None and issubclass(obj, learner_module.Learner):
        return None
    what = f"class {obj.__module__}.{obj.__qualname__}" if isinstance(obj, type) else f"a {type(obj).__name__}"
    return f"{what}, which does not subclass dsbench.Learner"


#: what each kind checks of a registered object: a reason it is unusable, or None
CHECKS = {"learners": _learner_problem}


@dataclass
class Entry:
    name: str
    target: Any  # the object, or a "module:attr" string until first use
    plugin: str
    kind: str = ""
    problem: str | None = None  # why the target is unusable; found at registration or first use

    def resolve(self) -> Any:
        if self.problem is None and isinstance(self.target, str) and ":" in self.target:
            modname, attr = self.target.split(":", 1)
            try:
                obj = importlib.import_module(modname)
                for part in attr.split("."):
                    obj = getattr(obj, part)
            except Exception as exc:  # the plugin's bug, reported as one line naming it
                self.problem = f"{self.target!r}, which cannot be imported ({type(exc).__name__}: {exc})"
            else:
                self.problem = self.check(obj)
                self.target = obj
        if self.problem is not None:
            raise PluginError(f"plugin {self.plugin!r} registers {self.kind[:-1]} {self.name!r} as {self.problem}: "
                              f"fix the plugin, or skip it with DSBENCH_BLOCK_PLUGINS={self.plugin}")
        return self.target

    def check(self, obj: Any) -> str | None:
        check = CHECKS.get(self.kind)
        return check(obj) if check is not None else None


class Registry:
    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def add(self, name: str, target: Any, plugin: str) -> Entry:
        """Add an entry; an object is checked now (a ``module:attr`` string on first use) and an unusable
        one is kept with its problem, so that using it names the plugin and what is wrong."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"plugin {plugin!r} registered a {self.kind[:-1]} without a name")
        if name in self._entries:
            other = self._entries[name].plugin
            raise ValueError(f"{self.kind[:-1]} {name!r} registered twice ({other!r} and {plugin!r})")
        entry = Entry(name, target, plugin, self.kind)
        if not (isinstance(target, str) and ":" in target):
            entry.problem = entry.check(target)
        self._entries[name] = entry
        return entry

    def names(self) -> list[str]:
        return sorted(self._entries)

    def entry(self, name: str) -> Entry:
        try:
            return self._entries[name]
        except KeyError:
            same_case = [n for n in self._entries if n.lower() == name.lower()]
            close = same_case or difflib.get_close_matches(name, self._entries, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise UnknownNameError(
                f"unknown {self.kind[:-1]} {name!r}{hint} (`dsbench plugins` lists what is installed)"
            ) from None

    def get(self, name: str) -> Any:
        return self.entry(name).resolve()

    def __contains__(self, name: str) -> bool:
        return name in self._entries

    def __iter__(self):
        return iter(self.names())


# the registries and the plugin manager they were built from: a new manager (plugins.reset) means new ones
_built: tuple[pluggy.PluginManager, dict[str, Registry]] | None = None


def reset() -> None:
    """Rebuild the registries on next use (after registering or unregistering a plugin object)."""
    global _built
    _built = None


def _build(pm: pluggy.PluginManager) -> dict[str, Registry]:
    infos = plugins.plugin_infos()
    regs = {kind: Registry(kind) for kind in KINDS}
    for kind in KINDS:
        hook = getattr(pm.hook, f"register_{kind}")
        for impl in hook.get_hookimpls():
            plugin_name = impl.plugin_name

            def register(name, target, _plugin=plugin_name, _kind=kind):
                entry = regs[_kind].add(name, target, _plugin)
                info = infos.get(_plugin)
                if info is not None:
                    info.registers.setdefault(_kind, []).append(name)
                    if entry.problem is not None and info.error is None:  # `dsbench plugins` shows it
                        info.error = f"{_kind[:-1]} {name!r} is {entry.problem}"

            impl.function(register=register)
    return regs


def registries() -> dict[str, Registry]:
    global _built
    pm = plugins.get_plugin_manager()
    if _built is None or _built[0] is not pm:
        _built = (pm, _build(pm))
    return _built[1]


def learners() -> Registry:
    return registries()["learners"]


def datasets() -> Registry:
    return registries()["datasets"]


def evaluators() -> Registry:
    return registries()["evaluators"]


def runners() -> Registry:
    return registries()["runners"]

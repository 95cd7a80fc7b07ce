"""Name -> object registries filled from the plugin hooks, with lazy ``module:attr`` resolution."""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass
from typing import Any

from dsbench.errors import UnknownNameError

KINDS = ("learners", "datasets", "evaluators", "runners")


@dataclass
class Entry:
    name: str
    target: Any  # the object, or a "module:attr" string until first use
    plugin: str

    def resolve(self) -> Any:
        if isinstance(self.target, str) and ":" in self.target:
            modname, attr = self.target.split(":", 1)
            obj = importlib.import_module(modname)
            for part in attr.split("."):
                obj = getattr(obj, part)
            self.target = obj
        return self.target


class Registry:
    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def add(self, name: str, target: Any, plugin: str) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"plugin {plugin!r} registered a {self.kind[:-1]} without a name")
        if name in self._entries:
            other = self._entries[name].plugin
            raise ValueError(f"{self.kind[:-1]} {name!r} registered twice ({other!r} and {plugin!r})")
        self._entries[name] = Entry(name, target, plugin)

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


_registries: dict[str, Registry] | None = None


def reset() -> None:
    global _registries
    _registries = None


def _build() -> dict[str, Registry]:
    from dsbench.plugins import get_plugin_manager, plugin_infos

    pm = get_plugin_manager()
    infos = plugin_infos()
    regs = {kind: Registry(kind) for kind in KINDS}
    for kind in KINDS:
        hook = getattr(pm.hook, f"register_{kind}")
        for impl in hook.get_hookimpls():
            plugin_name = impl.plugin_name

            def register(name, target, _plugin=plugin_name, _kind=kind):
                regs[_kind].add(name, target, _plugin)
                if _plugin in infos:
                    infos[_plugin].registers.setdefault(_kind, []).append(name)

            impl.function(register=register)
    return regs


def registries() -> dict[str, Registry]:
    global _registries
    if _registries is None:
        _registries = _build()
    return _registries


def learners() -> Registry:
    return registries()["learners"]


def datasets() -> Registry:
    return registries()["datasets"]


def evaluators() -> Registry:
    return registries()["evaluators"]


def runners() -> Registry:
    return registries()["runners"]

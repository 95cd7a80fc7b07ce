"""Plugin manager: built-in core plugins and installed distributions load the same way.

Entry-point group ``dsbench``. ``DSBENCH_LOAD_PLUGINS=a,b`` loads only those installed plugins
(an empty value loads none); ``DSBENCH_BLOCK_PLUGINS=a,b`` skips those. Built-ins always load.
A plugin that fails to import is reported by name and the rest load.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys
from dataclasses import dataclass, field

import pluggy

from dsbench import hookspecs

BUILTIN_PLUGINS = (
    "dsbench.builtin.learners",
    "dsbench.builtin.datasets",
    "dsbench.builtin.evaluators",
    "dsbench.ur5e.plugin",
)


@dataclass
class PluginInfo:
    name: str
    version: str
    module: str
    builtin: bool
    error: str | None = None
    registers: dict[str, list[str]] = field(default_factory=dict)


_pm: pluggy.PluginManager | None = None
_infos: dict[str, PluginInfo] = {}


def _env_list(var: str) -> set[str] | None:
    value = os.environ.get(var)
    if value is None:
        return None
    return {item.strip() for item in value.split(",") if item.strip()}


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide manager, created and loaded on first use."""
    global _pm
    if _pm is None:
        _pm = _load()
    return _pm


def plugin_infos() -> dict[str, PluginInfo]:
    get_plugin_manager()
    return _infos


def reset() -> None:
    """Forget the manager (tests that install or block plugins use this); the registries, built from
    the manager, follow on their next use."""
    global _pm
    _pm = None
    _infos.clear()


def _load() -> pluggy.PluginManager:
    pm = pluggy.PluginManager("dsbench")
    pm.add_hookspecs(hookspecs)
    for modname in BUILTIN_PLUGINS:
        module = importlib.import_module(modname)
        pm.register(module, name=modname)
        _infos[modname] = PluginInfo(modname, _core_version(), modname, builtin=True)

    only = _env_list("DSBENCH_LOAD_PLUGINS")
    blocked = _env_list("DSBENCH_BLOCK_PLUGINS") or set()
    for ep in importlib.metadata.entry_points(group="dsbench"):
        if ep.name in blocked or (only is not None and ep.name not in only):
            continue
        if pm.has_plugin(ep.name):
            continue
        dist = getattr(ep, "dist", None)
        version = dist.version if dist is not None else "?"
        info = PluginInfo(ep.name, version, ep.value, builtin=False)
        _infos[ep.name] = info
        try:
            module = ep.load()
            pm.register(module, name=ep.name)
        except Exception as exc:  # a broken plugin must not take the others down
            info.error = f"{type(exc).__name__}: {exc}"
            print(f"dsbench: plugin {ep.name!r} failed to load: {info.error}", file=sys.stderr)
    # A misspelled hook name (register_learner) is a bug in that plugin: fail loudly.
    pm.check_pending()
    return pm


def _core_version() -> str:
    from dsbench import __version__

    return __version__

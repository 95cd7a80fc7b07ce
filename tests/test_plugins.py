"""The plugin system: built-ins through the front door, third-party entry points, failures, selection."""

import importlib
import inspect
import re
import sys
from pathlib import Path

import pytest

from dsbench import hookspecs, plugins, registry
from dsbench.hookspecs import hookimpl

from throwaway import make_package


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    root = make_package(tmp_path / "site")
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    yield root
    sys.modules.pop("dsbench_throwaway", None)


def test_builtins_register_through_the_manager():
    assert "linear" in registry.learners()
    assert "lasa/GShape" in registry.datasets() and "lasa/six" in registry.datasets()
    assert len(registry.datasets().get("lasa/all")) == 30
    assert {"rmse", "dtw", "frechet", "sea", "vrmse", "final", "convergence", "fit_s", "infer_us", "throughput"} <= set(registry.evaluators())
    assert registry.learners().entry("linear").plugin == "dsbench.builtin.learners"


def test_a_registered_object_plugin_adds_a_learner_and_leaves_cleanly():
    from dsbench.baseline import LinearDS

    class Plugin:
        @hookimpl
        def register_learners(self, register):
            register("linear-copy", LinearDS)

    pm = plugins.get_plugin_manager()
    pm.register(Plugin(), name="temp")
    try:
        registry.reset()
        assert registry.learners().get("linear-copy") is LinearDS
    finally:
        pm.unregister(name="temp")
        registry.reset()
    assert "linear-copy" not in registry.learners()


def test_entry_point_plugin_is_found_versioned_and_lazy(third_party):
    infos = plugins.plugin_infos()
    assert infos["throwaway"].version == "0.3.1" and not infos["throwaway"].builtin
    assert {"decay", "boom", "sleepy"} <= set(registry.learners())
    registry.registries()
    assert infos["throwaway"].registers["learners"] == ["decay", "boom", "sleepy"]


def test_failing_plugin_is_reported_and_the_rest_load(tmp_path, monkeypatch, capsys):
    root = make_package(tmp_path / "site", name="dsbench_broken", source="raise ImportError('no module named nonexistent_dep')\n", ep_name="broken")
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    infos = plugins.plugin_infos()
    assert "ImportError" in infos["broken"].error and "nonexistent_dep" in infos["broken"].error
    assert "broken" in capsys.readouterr().err
    assert "linear" in registry.learners()


def test_misspelled_hook_fails(tmp_path, monkeypatch):
    source = "from dsbench.hookspecs import hookimpl\n@hookimpl\ndef register_learner(register):\n    pass\n"
    root = make_package(tmp_path / "site", name="dsbench_typo", source=source, ep_name="typo")
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    with pytest.raises(Exception, match="register_learner"):
        plugins.get_plugin_manager()


def test_environment_selects_and_blocks_plugins(third_party, monkeypatch):
    monkeypatch.setenv("DSBENCH_BLOCK_PLUGINS", "throwaway")
    assert "decay" not in registry.learners() and "linear" in registry.learners()
    plugins.reset()
    monkeypatch.delenv("DSBENCH_BLOCK_PLUGINS")
    monkeypatch.setenv("DSBENCH_LOAD_PLUGINS", "")
    assert "decay" not in registry.learners()
    plugins.reset()
    monkeypatch.setenv("DSBENCH_LOAD_PLUGINS", "throwaway")
    assert "decay" in registry.learners()


def test_unknown_names_suggest_close_matches():
    from dsbench.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match=r"did you mean lasa/GShape\?"):
        registry.datasets().get("lasa/Gshape")


def test_every_hook_is_documented_and_tested():
    here = Path(__file__).parent
    tests = "\n".join(p.read_text() for p in here.glob("test_*.py"))
    tests += "\n".join(p.read_text() for p in here.parent.glob("plugins/*/tests/test_*.py"))
    hooks = [name for name, fn in inspect.getmembers(hookspecs, inspect.isfunction) if name.startswith("register_")]
    assert set(hooks) == {"register_learners", "register_datasets", "register_evaluators", "register_runners", "register_commands"}
    for name in hooks:
        assert (getattr(hookspecs, name).__doc__ or "").strip(), f"hook {name} has no docstring"
        assert re.search(rf"def {name}\(", tests.replace(f"def {name}(register):\n    pass", "")), f"hook {name} has no test"


def test_runner_and_command_hooks(cli, tmp_path):
    source = '''
from dsbench.hookspecs import hookimpl

@hookimpl
def register_runners(register):
    register("echo-robot", dict)

@hookimpl
def register_evaluators(register):
    from dsbench.evaluation import Evaluator
    register("n_demos", Evaluator(lambda ev: float(len(ev.demos)), per_demo=False, unit="demos"))

@hookimpl
def register_datasets(register):
    register("extra/none", lambda: None)

@hookimpl
def register_commands(cli):
    p = cli.add_parser("hello", help="say hello")
    p.add_argument("--name", default="world")
    p.set_defaults(func=lambda args: print("hello " + args.name) or 0)
'''
    root = make_package(tmp_path / "site", name="dsbench_extras", source=source, ep_name="extras")
    env = {"PYTHONPATH": str(root)}
    res = cli("hello", "--name", "arm", env=env)
    assert res.returncode == 0 and res.stdout.strip() == "hello arm"
    res = cli("plugins", env=env)
    assert "extras 0.3.1" in res.stdout and "runners: echo-robot" in res.stdout and "evaluators: n_demos" in res.stdout
    assert "commands: hello" in res.stdout
    assert "echo-robot" in cli("runners", env=env).stdout


NOT_A_LEARNER = '''
from dsbench.hookspecs import hookimpl


class Imposter:
    """Looks like a learner, does not subclass dsbench.Learner."""

    name = "imposter"

    def fit(self, demos):
        return self


@hookimpl
def register_learners(register):
    register("imposter", Imposter)
    register("lazy-imposter", "dsbench_imposter:Imposter")
    register("missing", "dsbench_imposter_gone:Learner")
'''


def test_a_learner_that_is_not_a_Learner_is_one_line_naming_plugin_and_class(cli, tmp_path, toy_dataset):
    root = make_package(tmp_path / "site", name="dsbench_imposter", source=NOT_A_LEARNER, ep_name="imposter")
    env = {"PYTHONPATH": str(root)}
    for name, what in (("imposter", "class dsbench_imposter.Imposter, which does not subclass dsbench.Learner"),
                       ("lazy-imposter", "class dsbench_imposter.Imposter, which does not subclass dsbench.Learner"),
                       ("missing", "'dsbench_imposter_gone:Learner', which cannot be imported (ModuleNotFoundError")):
        res = cli("run", "-l", name, "-d", toy_dataset, "--results", tmp_path / "r", "-q", env=env)
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
        assert f"plugin 'imposter' registers learner {name!r} as {what}" in lines[0]
        assert "DSBENCH_BLOCK_PLUGINS=imposter" in lines[0]
        assert not (tmp_path / "r" / "rows").exists() or not any((tmp_path / "r" / "rows").iterdir())
    # `dsbench plugins` flags the plugin (the object is checked at registration) and lists the rest
    res = cli("plugins", env=env)
    assert res.returncode == 0
    assert "FAILED TO LOAD: learner 'imposter' is class dsbench_imposter.Imposter, which does not subclass" in res.stdout
    assert "linear" in cli("learners", env=env).stdout


def test_registry_builds_from_the_plugin_manager_it_sees():
    # plugins.reset() alone (no registry.reset()) gives registries built from the new manager
    pm = plugins.get_plugin_manager()
    assert "linear" in registry.learners()
    plugins.reset()
    assert plugins.get_plugin_manager() is not pm
    assert registry.learners().entry("linear").plugin == "dsbench.builtin.learners"
    assert plugins.plugin_infos()["dsbench.builtin.learners"].registers["learners"] == ["linear"]

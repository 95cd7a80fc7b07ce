"""dsbench.testing: check_learner catches a learner whose model files the registry cannot load."""

import pytest

from dsbench import plugins, registry
from dsbench.baseline import LinearDS
from dsbench.hookspecs import hookimpl
from dsbench.testing import check_learner, registered_names


class Misnamed(LinearDS):
    name = "linear_misnamed"  # registered below as "misnamed": load_model would look for the wrong name


class Renamed(LinearDS):
    name = "renamed"


def _register(**learners):
    class Plugin:
        @hookimpl
        def register_learners(self, register):
            for name, cls in learners.items():
                register(name, cls)

    plugins.get_plugin_manager().register(Plugin(), name="temp")
    registry.reset()


def test_check_learner_fails_a_learner_whose_name_is_not_its_registered_name():
    _register(misnamed=Misnamed, renamed=Renamed)
    try:
        assert registered_names(Misnamed) == ["misnamed"]
        with pytest.raises(AssertionError, match=r"Misnamed.name is 'linear_misnamed' but it is registered as "
                                                 r"'misnamed': set name = 'misnamed'"):
            check_learner(Misnamed)
        check_learner(Renamed)  # its name is the registered one: its model files load through the registry
    finally:
        plugins.get_plugin_manager().unregister(name="temp")
        registry.reset()


def test_registered_names_of_lazy_entries_and_unregistered_classes():
    assert registered_names(LinearDS) == ["linear"]
    assert registered_names(Misnamed) == []  # not registered: check_learner skips the registry round trip
    check_learner(Misnamed)

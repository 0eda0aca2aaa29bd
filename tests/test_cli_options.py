"""The command line's choices mirror the library's, and its defaults are the configurations'."""

import importlib
import inspect

import pytest

from cnmhe.cli import _logs, _models, _sim
from cnmhe.cli._options import MIRRORS
from cnmhe.learning import TrainConfig


@pytest.mark.parametrize("enum", list(MIRRORS), ids=lambda e: e.__name__)
def test_every_choice_is_a_library_value_and_back(enum):
    module, name = MIRRORS[enum].split(":")
    allowed = getattr(importlib.import_module(module), name)
    assert sorted(e.value for e in enum) == sorted(allowed)


def _default(command, option: str):
    value = inspect.signature(command).parameters[option].default.default
    return getattr(value, "value", value)


def test_train_and_select_defaults_are_the_training_configurations():
    cfg = TrainConfig()
    for command in (_models.train_command, _models.select_command):
        # None: the closed loop in the simulator (the configuration's), the force loss on logs
        assert _default(command, "loss") is None and cfg.loss.kind == "closed_loop"
        assert _default(command, "episodes") == cfg.max_episodes
        assert _default(command, "samples") == cfg.samples
    assert _default(_models.train_command, "net") == cfg.net
    assert _default(_models.train_command, "lr") is None and cfg.lr is None  # the loss's rate


def test_every_string_choice_of_the_cli_is_typed():
    """No command takes a free string where the library allows a fixed set (names of contexts
    and comma-separated lists are the free strings that remain)."""
    free = {"context", "contexts", "envs", "trajectories"}
    for module in (_logs, _models, _sim):
        for name, fn in inspect.getmembers(module, inspect.isfunction):
            if fn.__module__ != module.__name__:
                continue
            for p in inspect.signature(fn).parameters.values():
                if p.annotation in ("str", "str | None") and hasattr(p.default, "param_decls"):
                    assert p.name in free, f"{module.__name__}.{name}: --{p.name} is a str"

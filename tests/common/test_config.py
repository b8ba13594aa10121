"""Flags and PROCTOR_* variables derived from a config dataclass (common/config.py)."""
import argparse
from dataclasses import dataclass

import pytest

from common.config import Option, add_options, field_docs, option_values


@dataclass
class Example:
    """A config to derive flags from."""

    task: str = "active_track"
    """which task"""
    steps: int | None = None
    """env steps (none: the task's)"""
    period: float = 0.05
    """seconds per step"""
    sync: bool = False
    """lock-step"""
    oracle: bool = True
    """run the oracle"""
    stations: tuple[str, ...] | None = None
    """allowed stations"""


OPTIONS = (Option("task", env="X_TASK", choices=("active_track", "gauze_retrieve")), Option("steps", env="X_STEPS"),
           Option("period"), Option("sync", env="X_SYNC"), Option("oracle"), Option("stations"))


def parse(argv, environ=None):
    parser = add_options(argparse.ArgumentParser(), Example, OPTIONS, environ=environ or {})
    return Example(**option_values(parser.parse_args(argv), OPTIONS))


def test_defaults_come_from_the_dataclass():
    assert parse([]) == Example()


def test_flags_set_fields_with_their_types():
    cfg = parse(["--task", "gauze_retrieve", "--steps", "300", "--period", "0.1", "--sync", "--no-oracle",
                 "--stations", "a, b"])
    assert cfg == Example("gauze_retrieve", 300, 0.1, True, False, ("a", "b"))


@pytest.mark.parametrize("text, value", [("on", True), ("1", True), ("off", False), ("false", False)])
def test_bool_flags_take_an_optional_value(text, value):
    assert parse(["--sync", text]).sync is value
    assert parse(["--oracle", text]).oracle is value


def test_environment_gives_the_default_and_the_flag_wins():
    env = {"X_TASK": "gauze_retrieve", "X_STEPS": "77", "X_SYNC": "yes"}
    assert parse([], env) == Example("gauze_retrieve", 77, sync=True)
    assert parse(["--steps", "5", "--no-sync"], env).steps == 5
    assert parse(["--no-sync"], env).sync is False


def test_an_empty_variable_counts_as_unset():
    assert parse([], {"X_TASK": "", "X_STEPS": " "}) == Example()


def test_a_bad_variable_is_a_clear_error():
    with pytest.raises(SystemExit, match="X_STEPS='many'"):
        parse([], {"X_STEPS": "many"})


def test_a_bad_flag_value_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit):
        parse(["--sync", "maybe"])
    assert "--sync" in capsys.readouterr().err


def test_help_is_the_fields_docstring_with_default_and_variable():
    assert field_docs(Example)["steps"] == "env steps (none: the task's)"
    text = add_options(argparse.ArgumentParser(), Example, OPTIONS, environ={}).format_help()
    assert "which task (default active_track; env X_TASK)" in " ".join(text.split())
    assert "lock-step (default off; env X_SYNC)" in " ".join(text.split())

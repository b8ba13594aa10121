"""Command-line flags and `PROCTOR_*` variables derived from config dataclasses: each default is written once.

A service's config dataclass (`ActorConfig`, `LearnerServiceConfig`, ...) holds every default and,
in the docstring under each field, what the field means. Its `main.py` names which fields are flags
(and which of them also read a `PROCTOR_*` variable) with `Option`s; `add_options` turns them into
argparse arguments whose default is the environment variable when it is set and not empty, else the
dataclass default, and whose help is the field's docstring with the default and the variable;
`option_values` reads them back as the dataclass's keyword arguments.

    OPTIONS = (Option("task", env="PROCTOR_TASK", choices=TASK_NAMES), Option("deadline"), ...)
    add_options(parser, ActorConfig, OPTIONS)
    cfg = ActorConfig(**option_values(args, OPTIONS))

An empty variable counts as unset, so compose.yaml can pass `${PROCTOR_BUDGET:-}` through and leave
the default to the code.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import os
import textwrap
import types
import typing
from dataclasses import dataclass
from functools import lru_cache

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def parse_flag(text: str) -> bool:
    """`1/true/yes/on` or `0/false/no/off` (any case) as a bool; anything else is a ValueError."""
    t = str(text).strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise ValueError(f"expected one of {_TRUE + _FALSE}, got {text!r}")


def parse_assignments(items) -> dict:
    """`KEY=VALUE` strings (a `--set` flag's values) as a dict; VALUE is parsed as JSON, else kept as
    text. An item without `=` is a SystemExit naming it."""
    import json

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def check_learner_fields(overrides: dict) -> None:
    """SystemExit naming the keys of `overrides` that are no LearnerConfig field (a `--set` typo)."""
    from common.learner import LearnerConfig

    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(LearnerConfig)})
    if unknown:
        raise SystemExit(f"--set: {', '.join(unknown)} is no LearnerConfig field")


def parse_csv(text: str) -> tuple[str, ...] | None:
    """`a,b` as ('a', 'b'); an empty list as None."""
    items = tuple(s.strip() for s in str(text).split(",") if s.strip())
    return items or None


@dataclass(frozen=True)
class Option:
    """One config field exposed as a flag (default `--field-name`), optionally also read from `env`."""

    field: str
    flag: str | None = None
    env: str | None = None
    choices: tuple | None = None
    help: str | None = None
    """replaces the field's docstring in the help text"""

    @property
    def dest(self) -> str:
        return self.field

    @property
    def flag_name(self) -> str:
        return self.flag or "--" + self.field.replace("_", "-")


@lru_cache(maxsize=None)
def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (the string literal after its annotation)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body
        for node, nxt in zip(body, body[1:] + [None]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def field_default(cls, name: str):
    """The dataclass default of field `name` (default_factory called)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise ValueError(f"{cls.__name__}.{name} has no default")


def field_type(cls, name: str):
    """The field's scalar type: int, float, str, bool or tuple (None removed from an optional)."""
    hint = typing.get_type_hints(cls)[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        hint = args[0]
    origin = typing.get_origin(hint) or hint
    if origin in (tuple, list):
        return tuple
    if origin not in (int, float, str, bool):
        raise TypeError(f"{cls.__name__}.{name}: no flag for type {hint!r}")
    return origin


def _parse(kind, text: str):
    if kind is bool:
        return parse_flag(text)
    if kind is tuple:
        return parse_csv(text)
    return kind(text)


def option_default(cls, opt: Option, environ=None):
    """The environment variable's value if set and not empty, else the dataclass default."""
    environ = os.environ if environ is None else environ
    value = environ.get(opt.env) if opt.env else None
    if value is None or value.strip() == "":
        return field_default(cls, opt.field)
    try:
        return _parse(field_type(cls, opt.field), value)
    except ValueError as exc:
        raise SystemExit(f"{opt.env}={value!r}: {exc}") from None


def _show(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return "none" if value is None else str(value)


def add_options(parser: argparse.ArgumentParser, cls, options, environ=None) -> argparse.ArgumentParser:
    """argparse arguments for `options` of dataclass `cls` (see the module docstring)."""
    docs = field_docs(cls)
    for opt in options:
        kind = field_type(cls, opt.field)
        default = option_default(cls, opt, environ)
        text = opt.help or docs.get(opt.field, "")
        text += f" (default {_show(field_default(cls, opt.field))}" + (f"; env {opt.env})" if opt.env else ")")
        text = text.replace("%", "%%")
        kw = dict(dest=opt.dest, default=default, help=text.strip())
        if kind is bool:  # `--x`, `--x on|off|1|0|...` and `--no-x`
            parser.add_argument(opt.flag_name, nargs="?", const=True, type=parse_flag, metavar="on|off", **kw)
            parser.add_argument("--no-" + opt.flag_name[2:], dest=opt.dest, action="store_false",
                                help=argparse.SUPPRESS)
        else:
            parser.add_argument(opt.flag_name, type=lambda s, k=kind: _parse(k, s), choices=opt.choices,
                                metavar=opt.field.upper() if kind is tuple else None, **kw)
    return parser


def option_values(args: argparse.Namespace, options) -> dict:
    """The parsed values of `options`, keyed by field name (the dataclass's keyword arguments)."""
    return {opt.field: getattr(args, opt.dest) for opt in options}

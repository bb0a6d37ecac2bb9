"""Command lines generated from config dataclasses (one `--field` option per field).

    p = argparse.ArgumentParser()
    add_config_args(p, FinetuneConfig(), aliases={"planner.cost_terms": ("--cost_terms",)})
    cfg = config_from_args(FinetuneConfig(), vars(p.parse_args(argv)))

Help text and choices come from the field's metadata (`option` / `choice`), validation from the
dataclass's `__post_init__` (`parse_into` turns its ValueError into an argparse error, exit 2).
Types: bool → `--x / --no-x`; tuple → a comma-separated list; a `choice` field → argparse choices;
a nested dataclass field → dotted options (`--planner.test_iterations`). Options default to
"not given" (argparse.SUPPRESS): `config_from_args` changes only the fields the command line sets,
so a script can start from any base config (e.g. a checkpoint's planner settings).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import typing
from collections.abc import Callable, Mapping
from enum import StrEnum
from typing import Any, TypeVar

T = TypeVar("T")
HELP, CHOICES, OPTIONAL, CLI = "help", "choices", "optional", "cli"


def option(default: Any = dataclasses.MISSING, help: str = "", **cli: Any) -> Any:
    """A dataclass field with its help text; `cli` holds extra argparse settings (`const`: the value of
    a bare `--x`, `required`: the command line must give it, `skip`: no option)."""
    return dataclasses.field(default=default, metadata={HELP: help, CLI: cli})


def choice(choices: type[StrEnum], default: str, help: str = "", optional: bool = False) -> Any:
    """A string field restricted to a `StrEnum`'s values ("" also allowed when `optional`)."""
    meta = {HELP: help, CHOICES: choices, OPTIONAL: optional, CLI: {}}
    return dataclasses.field(default=default, metadata=meta)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def coerce_choices(cfg: Any) -> None:
    """Validate every `choice` field of a (frozen) dataclass and store its value as the enum member;
    ValueError naming the field and the allowed values otherwise."""
    for f in dataclasses.fields(cfg):
        enum = f.metadata.get(CHOICES)
        value = getattr(cfg, f.name)
        if enum is None or (value == "" and f.metadata.get(OPTIONAL)):
            continue
        try:
            object.__setattr__(cfg, f.name, enum(value))
        except ValueError:
            allowed = ", ".join(m.value for m in enum)
            raise ValueError(f"{f.name} must be one of {allowed}, got {value!r}") from None


def _list_of(kind: type) -> Callable[[str], tuple]:
    def parse(text: str) -> tuple:
        items = tuple(t.strip() for t in text.split(","))
        if not all(items):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        return tuple(kind(t) for t in items)

    parse.__name__ = f"comma-separated {kind.__name__} list"
    return parse


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        value = ",".join(str(v) for v in value)
    return str(value).replace("%", "%%") if value != "" else '""'


def _kwargs(f: dataclasses.Field, kind: Any, value: Any) -> dict[str, Any]:
    help_text = f.metadata.get(HELP, "").replace("%", "%%")
    cli = dict(f.metadata.get(CLI, {}))
    if "default" not in help_text and not cli.get("required"):
        help_text += f" (default: {_shown(value)})"
    kw: dict[str, Any] = {"default": argparse.SUPPRESS, "help": help_text}
    if CHOICES in f.metadata:
        kw["choices"] = [m.value for m in f.metadata[CHOICES]]
    elif kind is bool:
        kw["action"] = argparse.BooleanOptionalAction
    elif typing.get_origin(kind) is tuple:
        kw["type"], kw["metavar"] = _list_of(typing.get_args(kind)[0]), "A,B,…"
    else:
        kw["type"] = kind
    if "action" not in kw and "choices" not in kw:
        kw["metavar"] = kw.get("metavar", f.name.upper())
    if "const" in cli:
        kw["nargs"], kw["const"] = "?", cli.pop("const")
    kw.update(cli)
    return kw


def add_config_args(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    base: Any,
    prefix: str = "",
    skip: tuple[str, ...] = (),
    aliases: Mapping[str, tuple[str, ...]] | None = None,
) -> None:
    """One option per field of the dataclass instance `base` (its values are the shown defaults).

    skip: dotted field names left out; aliases: dotted field name → extra option strings."""
    aliases = aliases or {}
    hints = _hints(type(base))
    for f in dataclasses.fields(base):
        name = prefix + f.name
        value = getattr(base, f.name)
        if name in skip or f.metadata.get(CLI, {}).get("skip"):
            continue
        if dataclasses.is_dataclass(value):
            add_config_args(parser, value, f"{name}.", skip, aliases)
            continue
        kw = _kwargs(f, hints[f.name], value)
        kw.pop("skip", None)
        parser.add_argument(f"--{name}", *aliases.get(name, ()), dest=name, **kw)


def config_from_args(base: T, args: Mapping[str, Any], prefix: str = "") -> T:
    """`base` with the fields named in `args` (dotted keys for nested fields) replaced; other keys are
    ignored. Validation is the dataclass's own (ValueError)."""
    changes = {}
    for f in dataclasses.fields(base):  # type: ignore[arg-type]
        name, value = prefix + f.name, getattr(base, f.name)
        if dataclasses.is_dataclass(value):
            nested = config_from_args(value, args, f"{name}.")
            if nested is not value:
                changes[f.name] = nested
        elif name in args:
            changes[f.name] = args[name]
    return dataclasses.replace(base, **changes) if changes else base  # type: ignore[type-var]


def parse_into(parser: argparse.ArgumentParser, base: T, args: Mapping[str, Any]) -> T:
    """`config_from_args`, a validation error reported as the parser's error (exit 2)."""
    try:
        return config_from_args(base, args)
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))

"""Typed configs: one error type, one file reader, one dict -> dataclass path, CLI flags from fields.

Every config of the suite (``GenerateConfig``, ``ExploreConfig``, ``BenchmarkConfig``,
``TrainConfig``) is a frozen dataclass validated in ``__post_init__``; bad values raise
:class:`ConfigError` with one line.  :func:`add_arguments` derives a command's flags from the
fields (``max_time`` -> ``--max-time``; a bool defaulting to True -> ``--no-<name>``), so defaults
are written once, in the dataclass.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A config that cannot be used (raised before any heavy work starts; one-line message)."""


def read_config_file(path) -> dict:
    """Parse YAML (``.yaml``/``.yml``), TOML (``.toml``) or JSON (anything else) into a mapping."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            doc = yaml.safe_load(text) or {}
        elif path.suffix == ".toml":
            import tomllib

            doc = tomllib.loads(text)
        else:
            doc = json.loads(text)
    except Exception as exc:  # noqa: BLE001 -- any parser error becomes one clear line
        raise ConfigError(f"{path}: cannot parse config ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: config must be a mapping of option names to values")
    return doc


def from_dict(cls, d: dict, where: str = "config", **overrides):
    """Build dataclass ``cls`` from a mapping; unknown keys and bad values raise :class:`ConfigError`.

    ``overrides`` that are not None win over ``d``; lists become tuples where the default is one.
    """
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: must be a mapping of option names to values, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(fields))}")
    doc = {**d, **{k: v for k, v in overrides.items() if v is not None}}
    for k, v in list(doc.items()):
        if isinstance(v, list) and isinstance(fields[k].default, tuple):
            doc[k] = tuple(v)
    hints = typing.get_type_hints(cls)
    for k, v in doc.items():
        problem = _type_problem(hints.get(k), v)
        if problem:
            raise ConfigError(f"{where}: {k} must be {problem}, got {v!r:.60}")
    try:
        return cls(**doc)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}" if where != "config" else str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {' '.join(str(exc).split())}") from None


def _type_problem(hint, value) -> str | None:
    """What ``value`` should have been for a field annotated ``hint`` (None if it fits, or the hint is
    not a plain type: optional and union fields are left to the dataclass's own checks)."""
    if hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return None if ok else "a number"
    if hint is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else "an integer"
    if hint is bool:
        return None if isinstance(value, bool) else "true or false"
    if hint is str:
        return None if isinstance(value, str) else "a string"
    if hint is tuple:  # a list in a file, or a comma-separated string on the command line
        return None if isinstance(value, (tuple, str)) else "a list"
    return None


def from_file(cls, path, **overrides):
    """:func:`read_config_file` then :func:`from_dict` (the file's name in every error)."""
    return from_dict(cls, read_config_file(path), where=str(path), **overrides)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser, cls, exclude: tuple = (), help: dict | None = None,
                  include: tuple | None = None, unset: bool = False) -> None:
    """Add one flag per field of dataclass ``cls`` (defaults shown from the dataclass).

    ``include`` limits the fields; ``unset`` leaves every flag at None when not given (so a
    config file can supply the value) while the help still shows the dataclass default.
    """
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in exclude or (include is not None and f.name not in include):
            continue
        text = (help or {}).get(f.name, "")
        default = f.default
        kind = hints.get(f.name)
        if kind is bool or isinstance(default, bool):
            extra = {"default": None} if unset else {}
            if default:  # the flag turns it off: say so, not what the field does when on
                off = f"do not {text[0].lower()}{text[1:]} (on by default)" if text else "(on by default)"
                parser.add_argument(_flag("no_" + f.name), dest=f.name, action="store_false", help=off, **extra)
            else:
                parser.add_argument(_flag(f.name), dest=f.name, action="store_true", help=text, **extra)
            continue
        base = type(default) if default is not None and not isinstance(default, tuple) else None
        if base is None:  # Optional[...] or a tuple: take the first concrete type
            args = [a for a in typing.get_args(kind) if a is not type(None)]
            base = args[0] if args and args[0] in (int, float, str) else str
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        parser.add_argument(_flag(f.name), dest=f.name, type=base, default=None if unset else default,
                            help=f"{text} (default {shown})".strip())


def values_from_args(cls, args: argparse.Namespace) -> dict[str, Any]:
    """The field values of ``cls`` found on ``args``."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}


__all__ = ["ConfigError", "read_config_file", "from_dict", "from_file", "add_arguments", "values_from_args"]

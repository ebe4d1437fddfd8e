"""Configuration from dataclasses, a TOML/JSON file and the command line: one way for every
package (the learner's ``HitlConfig``, the studies' configs, the strokes studies).

Precedence: a dataclass's defaults < a config file (``--config FILE``, optionally one
``[section]`` of it) < ``--field value`` options.  Any unknown field, of a file or of an
override, raises :class:`ConfigError` naming it, and so does a value of the wrong type.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any, get_type_hints


class ConfigError(ValueError):
    """A configuration file or override that names an unknown field or a bad value."""



def _coerce(cls, name, value):
    hints = get_type_hints(cls)
    t = hints[name]
    try:
        if t is bool and isinstance(value, str):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(value)
        if t in (int, float, str, bool):
            if t is int and isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return t(value)
        return value
    except (TypeError, ValueError):
        raise ConfigError(f"field {name!r} of {cls.__name__} expects {t.__name__}; got {value!r}") from None


def from_mapping(cls, mapping: dict[str, Any], base=None):
    """Build ``cls`` from a mapping, naming any unknown field."""
    known = {f.name for f in fields(cls)}
    unknown = set(mapping) - known
    if unknown:
        raise ConfigError(f"unknown field(s) for {cls.__name__}: {', '.join(sorted(unknown))}; "
                          f"known: {', '.join(sorted(known))}")
    values = dataclasses.asdict(base) if base is not None else {}
    values.update({k: _coerce(cls, k, v) for k, v in mapping.items()})
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(str(exc)) from None


def load_file(path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"config file not found: {path}")
    try:
        if path.suffix == ".json":
            return json.loads(path.read_text())
        return tomllib.loads(path.read_text())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def add_dataclass_args(parser: argparse.ArgumentParser, cls, prefix: str = "") -> None:
    """One ``--field`` option per dataclass field (default None: 'not given')."""
    for f in fields(cls):
        parser.add_argument(f"--{prefix}{f.name}", dest=f"{prefix}{f.name}", default=None,
                            help=f"{cls.__name__}.{f.name} (default {f.default!r})")


def resolve(cls, args: argparse.Namespace, section: str | None = None, prefix: str = "", base=None):
    """Defaults < config file (``args.config``, optional ``[section]``) < command line."""
    mapping: dict[str, Any] = {}
    cfg_path = getattr(args, "config", None)
    if cfg_path:
        data = load_file(cfg_path)
        if section is not None:
            data = data.get(section, {})
            if not isinstance(data, dict):
                raise ConfigError(f"{cfg_path}: [{section}] must be a table")
        mapping.update(data)
    for f in fields(cls):
        v = getattr(args, f"{prefix}{f.name}", None)
        if v is not None:
            mapping[f.name] = v
    return from_mapping(cls, mapping, base=base)

"""Configuration from dataclasses, a TOML/JSON file and the command line: one way for every
package (the learner's ``HitlConfig``, the studies' configs, the strokes studies).

Precedence: a dataclass's defaults < a config file (``--config FILE``, optionally one
``[section]`` of it) < ``--field value`` options.  Any unknown field, of a file or of an
override, raises :class:`ConfigError` naming it, and so does a value of the wrong type: a
field is exactly of its type (``d_steps = true`` is not an integer, ``seeds = 0`` not the
string ``"0"``), and a float is finite (no NaN or infinity).  A file's tables are checked
against the sections a command reads (:func:`check_sections`: ``[studdy]`` is an error).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import io
import json
import math
import textwrap
import tokenize
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any, Iterable, get_type_hints

from sim.errors import UserError


class ConfigError(UserError, ValueError):
    """A configuration file or override that names an unknown field or a bad value."""


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")
_KINDS = {bool: "a boolean (true or false)", int: "an integer", float: "a finite number", str: "a string"}


def _coerce(cls, name, value):
    """``value`` (from a file, or a string from the command line) as the field's type, exactly."""
    t = get_type_hints(cls)[name]
    if t not in _KINDS:
        return value
    text = value.strip() if isinstance(value, str) else None
    out = None
    if t is bool:
        out = value if isinstance(value, bool) else (True if text and text.lower() in _TRUE else
                                                     False if text and text.lower() in _FALSE else None)
    elif t is int and not isinstance(value, bool):
        if isinstance(value, int):
            out = value
        elif isinstance(value, float) and value.is_integer():
            out = int(value)
        elif text is not None:
            try:
                out = int(text)
            except ValueError:
                pass
    elif t is float and not isinstance(value, bool) and isinstance(value, (int, float, str)):
        try:
            f = float(text if text is not None else value)
        except (ValueError, OverflowError):
            f = None
        out = f if f is not None and math.isfinite(f) else None
    elif t is str and isinstance(value, str):
        out = value
    if out is None:
        raise ConfigError(f"field {name!r} of {cls.__name__} expects {t.__name__}, {_KINDS[t]}; got {value!r}")
    return out


def checked_fields(cls, mapping: dict[str, Any]) -> dict[str, Any]:
    """The mapping's values as ``cls``'s field types, naming any unknown field or bad value."""
    known = {f.name for f in fields(cls)}
    unknown = set(mapping) - known
    if unknown:
        raise ConfigError(f"unknown field(s) for {cls.__name__}: {', '.join(sorted(map(repr, unknown)))}; "
                          f"known: {', '.join(sorted(known))}")
    return {k: _coerce(cls, k, v) for k, v in mapping.items()}


def from_mapping(cls, mapping: dict[str, Any], base=None):
    """Build ``cls`` from a mapping, naming any unknown field."""
    values = dataclasses.asdict(base) if base is not None else {}
    values.update(checked_fields(cls, mapping))
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(str(exc)) from None


def load_file(path) -> dict[str, Any]:
    """A TOML (or, ending in ``.json``, JSON) config file's data: a table."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}" if not path.exists() else f"{path}: not a file")
    try:
        text = path.read_text(encoding="utf-8")
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to be a config file") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file holds tables, not a {type(data).__name__}")
    return data


def check_sections(path, sections: Iterable[str]) -> None:
    """A config file whose top level holds only the tables ``sections`` (e.g. ``[study]`` and
    ``[hitl]``): a misspelt table is an error, not silently ignored."""
    if not path:
        return
    allowed = set(sections)
    data = load_file(path)
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) or field(s) {', '.join(map(repr, unknown))} at the top level; "
                          f"allowed: {', '.join(f'[{s}]' for s in sorted(allowed))}")
    for name in allowed & set(data):
        if not isinstance(data[name], dict):
            raise ConfigError(f"{path}: [{name}] must be a table; got {data[name]!r}")


def option_name(field: str, prefix: str = "") -> str:
    """The command-line spelling of a field: lower-case-with-hyphens, the papers' symbols kept
    (``efficiency_users`` is ``--efficiency-users``; ``N_p`` under ``hitl-`` is ``--hitl-N-p``)."""
    return f"--{prefix}{field.replace('_', '-')}"


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """Each field's meaning, read from the comment on its line in the class's source and the
    standalone comment lines that continue it (a ``#`` followed by at least two spaces, aligned
    under the first); a subclass's comment overrides its base's."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass) and klass is not cls:
            out.update(field_docs(klass))
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return out
    names = {f.name for f in fields(cls)}
    docs: dict[str, list[str]] = {}
    current, line_start, depth = None, True, 0
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        depth += {tokenize.INDENT: 1, tokenize.DEDENT: -1}.get(tok.type, 0)
        if tok.type == tokenize.COMMENT:
            text = tok.string[1:]
            standalone = not tok.line[: tok.start[1]].strip()
            if current and (not standalone or text.startswith("  ")):
                docs[current].append(text.strip())
            elif standalone:
                current = None
        elif line_start and tok.type == tokenize.NAME:  # a statement of the class body, or deeper
            current = tok.string if depth == 1 and tok.string in names else None
            if current:
                docs[current] = []
        if tok.type not in (tokenize.COMMENT, tokenize.NL):
            line_start = tok.type in (tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)
    return out | {k: " ".join(v) for k, v in docs.items() if v}


def add_dataclass_args(parser: argparse.ArgumentParser, cls, prefix: str = "", title: str | None = None) -> None:
    """One option per dataclass field (default None: 'not given'), spelt by :func:`option_name`,
    its help the field's comment and its default.  A boolean field's option may stand alone
    for true (``--quiet`` is ``--quiet true``).  ``cls.OPTION_GROUPS`` (a class variable: group
    title -> field names) sorts the options into groups of the help; the other fields go into
    one group, ``title`` (default: the class's name)."""
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    groups: dict[str, argparse._ArgumentGroup] = {}
    where = {name: g for g, names in getattr(cls, "OPTION_GROUPS", {}).items() for name in names}

    def group(name):
        if isinstance(parser, argparse._ArgumentGroup):  # a group given: its options stay in it
            return parser
        if name not in groups:
            groups[name] = parser.add_argument_group(name)
        return groups[name]

    for f in fields(cls):
        flag = hints.get(f.name) is bool
        doc = docs.get(f.name, "").rstrip(".")
        default = f.default if f.default is not dataclasses.MISSING else None
        shown = "''" if default == "" else str(default).lower() if isinstance(default, bool) else default
        help_ = f"{doc} (default {shown})" if doc else f"(default {shown})"
        group(where.get(f.name, title or cls.__name__)).add_argument(
            option_name(f.name, prefix), dest=f"{prefix}{f.name}", default=None,
            **({"nargs": "?", "const": "true", "metavar": "BOOL"} if flag
               else {"metavar": _metavar(hints.get(f.name))}),
            help=help_.replace("%", "%%"))


def _metavar(t) -> str:
    return {int: "INT", float: "X", str: "TEXT"}.get(t, "VALUE")


def resolve(cls, args: argparse.Namespace, section: str | None = None, prefix: str = "", base=None):
    """Defaults < config file (``args.config``, optional ``[section]``) < command line.  An
    error in the file names the file (and its table); one in an option names the option."""
    return from_mapping(cls, given_values(cls, args, section, prefix), base=base)


def given_values(cls, args: argparse.Namespace, section: str | None = None, prefix: str = "") -> dict[str, Any]:
    """The fields of ``cls`` a person set, in the config file or on the command line (the latter
    winning), as their types: what :func:`resolve` lays over the defaults."""
    mapping: dict[str, Any] = {}
    cfg_path = getattr(args, "config", None)
    if cfg_path:
        data = load_file(cfg_path)
        where = f"{cfg_path}" + (f" [{section}]" if section is not None else "")
        if section is not None:
            data = data.get(section, {})
            if not isinstance(data, dict):
                raise ConfigError(f"{where} must be a table")
        try:
            mapping.update(checked_fields(cls, data))
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    for f in fields(cls):
        v = getattr(args, f"{prefix}{f.name}", None)
        if v is not None:
            try:
                mapping[f.name] = _coerce(cls, f.name, v)
            except ConfigError as exc:
                raise ConfigError(f"{option_name(f.name, prefix)}: {exc}") from None
    return mapping

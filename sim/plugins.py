"""Parts plugged in from outside the package by import path: ``module:attribute`` (a module on
``sys.path``, e.g. ``my_lab.models:factory``) or ``path/to/file.py:attribute`` (a file anywhere,
loaded under its own name).  The learner's pair-selection rules, the study's preference models and
the oracle users' tastes all take one (``hitl.selection``, ``studies.ten_users.train``,
``oracles.users``).  Anything wrong with the path is a :class:`~sim.config.ConfigError` naming it,
raised when the setting is checked, before any work starts.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from functools import cache
from pathlib import Path

from sim.config import ConfigError


def is_plugin(spec: str) -> bool:
    """Whether a setting names a part by import path (``module:attribute``) rather than by name."""
    return isinstance(spec, str) and ":" in spec


@cache
def _module(where: str):
    if where.endswith(".py"):
        path = Path(where).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"{where}: no such file")
        name = "plugin_" + hashlib.blake2b(str(path).encode(), digest_size=6).hexdigest() + "_" + path.stem
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # spawned workers and pickles find it again by the same path
        spec.loader.exec_module(module)
        return module
    return importlib.import_module(where)


def load_plugin(spec: str, what: str, callable_: bool = True):
    """The object ``spec`` names (``module:attribute`` or ``file.py:attribute``); ``what`` says
    what it is for, in the error: ``load_plugin("my_rules:closest", "a pair-selection rule")``."""
    where, _, attr = str(spec).rpartition(":")
    if not where or not attr.isidentifier():
        raise ConfigError(f"{what} {spec!r}: expected MODULE:NAME or FILE.py:NAME")
    try:
        module = _module(where)
    except ConfigError as exc:
        raise ConfigError(f"{what} {spec!r}: {exc}") from None
    except ModuleNotFoundError as exc:
        raise ConfigError(f"{what} {spec!r}: no module {exc.name!r} (is its folder on PYTHONPATH?)") from None
    except Exception as exc:  # the plug-in's own import failed: say so, with its message
        raise ConfigError(f"{what} {spec!r}: importing {where} failed: {type(exc).__name__}: {exc}") from None
    if not hasattr(module, attr):
        raise ConfigError(f"{what} {spec!r}: {where} has no {attr!r}")
    obj = getattr(module, attr)
    if callable_ and not callable(obj):
        raise ConfigError(f"{what} {spec!r}: {attr} is not callable")
    return obj

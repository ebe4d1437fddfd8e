"""Synthetic users: style measurements from images, the answer model, the default panel of ten
and the satisfaction survey.  An oracle sees images only, never the learner.

    from oracles import load_panel, survey
    users = load_panel()            # the default ten (oracles/panels/default.toml)
    answers = users[0].answer_batch(queries)

Modules: ``style`` (the style measurements and descriptors), ``images`` (the images' input
contract), ``skeleton`` (a glyph's skeleton), ``measure_kernels`` (the measurements' numba
kernels), ``hershey`` (printed templates of print-likeness), ``reference`` (z units against
ordinary handwriting), ``legibility`` (the legibility judge), ``users`` (``OracleUser``:
utility, gate, answer model), ``panel`` (panel files), ``satisfaction`` (the survey).  The
names below are imported on first use, so ``import oracles`` stays light.
"""
from importlib import import_module

_EXPORTS = {
    "Axis": "oracles.users", "Gate": "oracles.users", "OracleUser": "oracles.users",
    "PanelError": "oracles.panel", "load_panel": "oracles.panel", "save_panel": "oracles.panel",
    "survey": "oracles.satisfaction", "survey_details": "oracles.satisfaction",
    "survey_numerals": "oracles.satisfaction",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'oracles' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)

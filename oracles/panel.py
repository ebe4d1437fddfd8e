"""Panels of oracle users, loaded from TOML or JSON so that anyone can define new users.

``load_panel()`` gives the default ten (``oracles/panels/default.toml``); ``load_panel(path)``
reads any panel file; ``save_panel(users, path)`` writes one (start from the default with
``python -m oracles.panel --dump my_panel.toml``).  The format (TOML shown; JSON has the
same structure)::

    title = "my panel"                 # optional
    [defaults]                         # optional: applies to every user unless it says otherwise
    temperature = 1.0                  # Bradley-Terry temperature T (> 0)
    mistake_rate = 0.05                # share of uniformly random clicks, [0, 1]
    both_threshold = 0.1               # |u_l - u_r| at or below which the answer is Both (>= 0)
    gate = { weight = 3.0, confident = 0.95, illegible = 0.5, typical_weight = 1.0, atypical = 1.0 }
                                       # the legibility gate (oracles.users), or false: none
    # human-like behaviours (oracles.users, "Answer model"), each off when left out:
    position_bias = 0.2                # P(Left) - P(Right) on a pair of equal utility, (-1, 1)
    fatigue = 0.05                     # mistake rate added per 100 answers of a session, [0, 1]
    fatigue_neither = 0.02             # share of Neither (a tired pass) added per 100 answers, [0, 1]
    inconsistency = 0.1                # rate at which a pair asked twice is answered differently,
                                       # [0, 0.5]; left out: every ask drawn afresh (Bradley-Terry)
    skip_threshold = 0.3               # |u_l - u_r| at or below which the answer is Neither (a skip),
                                       # checked after Both (>= 0; 0: never)

    [[users]]
    name = "Ada"                       # required, unique
    description = "formal: ..."        # required, one line
    seed = 1                           # optional non-negative integer (default: derived from the name)
    taste = "my_tastes.py:top_heavy"   # optional: any function of the images, by import path (a
    taste_weight = 2.0                 # relative FILE.py is found beside the panel file), and its weight
    [users.axes]                       # required (unless a taste is given): measurement = {target, ...}
    print_likeness = { target = 2.5, weight = 3.0 }            # units "z" (default) or "raw"
    slant = { target = 0.0, scale = 8.0, units = "raw", weight = 2.0 }
    thickness = { target = 1.0, drift = -0.5 }                 # drift: the target's move per 100
                                                               # answers (a taste that changes)

A malformed file raises :class:`PanelError` naming the file and the field, e.g.
``panel.toml: users[2].axes.thickness.weight: expected a number, got 'heavy'``; whatever a file
holds, loading it either gives valid users or raises :class:`PanelError` (never another error,
a hang or a user with a non-finite utility; ``tests/test_oracles_panel.py`` holds it with
hypothesis).  What is checked:

* a name is a safe user name (``hitl.feedback.check_user_name``: 1-32 ASCII letters, digits,
  ``_ - .``, starting with a letter or digit), unique in the panel;
* a description (and the title) one line of printable text, at most 200 characters;
* every number finite and in its range (``oracles.users.LIMITS``): ``target`` in [-1000, 1000],
  ``weight`` in [0, 1000], ``scale`` in [0.001, 1000], ``temperature`` in [0.001, 1000],
  ``mistake_rate`` in [0, 1], ``both_threshold`` and ``skip_threshold`` in [0, 1000],
  ``position_bias`` in [-0.999, 0.999], ``fatigue`` and ``fatigue_neither`` in [0, 1],
  ``inconsistency`` in [0, 0.5], an axis's ``drift`` in [-1000, 1000]; the gate's ``weight``,
  ``typical_weight`` and ``atypical`` in [0, 1000], ``illegible`` and ``confident`` in
  [1e-6, 1] with ``illegible <= confident``; ``seed`` an integer in [0, 2**63 - 1].
"""
from __future__ import annotations

import json
import tomllib
from pathlib import Path

from collections import Counter

from hitl.feedback import check_user_name
from oracles import style
from oracles.users import (BEHAVIOUR_FIELDS, OFF, SEED_MAX, UNITS, Axis, Gate, OracleUser, check_description,
                           out_of_range)
from sim.errors import Parser, UserError, one_error_path
from sim.seeding import stream_seed

DEFAULT_PANEL = Path(__file__).parent / "panels" / "default.toml"
TOP_FIELDS = {"title", "defaults", "users"}
USER_FIELDS = {"name", "description", "seed", "temperature", "mistake_rate", "both_threshold", "gate", "axes",
               "skip_threshold", "position_bias", "fatigue", "fatigue_neither", "inconsistency", "taste",
               "taste_weight"}
DEFAULT_FIELDS = USER_FIELDS - {"name", "description", "axes", "seed", "taste", "taste_weight"}
AXIS_FIELDS = {"target", "weight", "scale", "units", "drift"}
GATE_FIELDS = {"weight", "confident", "illegible", "typical_weight", "atypical"}


class PanelError(UserError, ValueError):
    """A panel file that cannot be read or does not describe valid users."""


# --------------------------------------------------------------------------- reading

def read_panel_data(path) -> dict:
    """The raw data of a ``.toml`` or ``.json`` panel file."""
    path = Path(path)
    if not path.exists():
        raise PanelError(f"panel file not found: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            with open(path, "rb") as fh:
                return tomllib.load(fh)
        if suffix == ".json":
            with open(path, encoding="utf-8") as fh:
                return json.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise PanelError(f"{path}: not valid TOML: {exc}") from None
    except json.JSONDecodeError as exc:
        raise PanelError(f"{path}: not valid JSON: {exc}") from None
    except UnicodeDecodeError as exc:
        raise PanelError(f"{path}: not UTF-8 text: {exc}") from None
    except RecursionError:
        raise PanelError(f"{path}: nested too deeply to be a panel") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise PanelError(f"{path}: not a readable panel: {exc}") from None
    except IsADirectoryError:
        raise PanelError(f"{path}: a folder, not a panel file") from None
    raise PanelError(f"{path}: a panel file must end in .toml or .json")


def load_panel(path: str | Path | None = None) -> list[OracleUser]:
    """The users of a panel file; ``None`` gives the default ten."""
    path = DEFAULT_PANEL if path is None else Path(path)
    return parse_panel(read_panel_data(path), source=str(path))


def _number(value, where: str, key: str) -> float:
    """A number of the panel, finite and in the range of ``key`` (``oracles.users.LIMITS``)."""
    why = out_of_range(key, value)
    if why:
        raise PanelError(f"{where}: {why}")
    return float(value)


def _table(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise PanelError(f"{where}: expected a table, got {type(value).__name__} {value!r}")
    return value


def _no_unknown(table: dict, allowed: set, where: str):
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise PanelError(f"{where}: unknown field(s) {', '.join(map(repr, unknown))}; "
                         f"allowed: {', '.join(sorted(allowed))}")


def _gate(value, where: str, base: dict | None) -> Gate | None:
    if value is False:
        return None
    if value is True:
        value = {}
    g = dict(base or {})
    g.update(_table(value, where))
    _no_unknown(g, GATE_FIELDS, where)
    kw = {k: _number(v, f"{where}.{k}", f"gate.{k}") for k, v in g.items()}
    illegible = kw.get("illegible", Gate.illegible)
    confident = kw.get("confident", Gate.confident)
    if not 0.0 < illegible <= confident <= 1.0:
        raise PanelError(f"{where}: need 0 < illegible <= confident <= 1, got illegible={illegible}, "
                         f"confident={confident}")
    return Gate(**kw)


def _axis(measure: str, value, where: str) -> Axis:
    if measure not in style.MEASUREMENTS:
        raise PanelError(f"{where}: unknown measurement {measure!r}; choose from {', '.join(style.NAMES)}")
    t = _table(value, where)
    _no_unknown(t, AXIS_FIELDS, where)
    if "target" not in t:
        raise PanelError(f"{where}.target: missing (the preferred value of {measure})")
    kw = {"target": _number(t["target"], f"{where}.target", "target")}
    for k in ("weight", "scale", "drift"):
        if k in t:
            kw[k] = _number(t[k], f"{where}.{k}", k)
    units = t.get("units", "z")
    if units not in UNITS:
        raise PanelError(f"{where}.units: must be one of {', '.join(map(repr, UNITS))}, got {units!r}")
    return Axis(measure, units=units, **kw)


def _user(raw, defaults: dict, where: str, source: str) -> OracleUser:
    u = _table(raw, where)
    name = u.get("name")
    if not isinstance(name, str) or not name:
        raise PanelError(f"{where}.name: required, a non-empty string; got {name!r}")
    try:
        check_user_name(name)
    except ValueError as exc:
        raise PanelError(f"{where}.name: {exc}") from None
    where = f"{where} ({name!r})"
    _no_unknown(u, USER_FIELDS, where)
    why = check_description(u.get("description"))
    if why:
        raise PanelError(f"{where}.description: {why}")
    desc = u["description"]
    kw = {}
    for k in BEHAVIOUR_FIELDS:
        if k in u or k in defaults:
            src = f"{where}.{k}" if k in u else f"{source}: defaults.{k}"
            kw[k] = _number(u.get(k, defaults.get(k)), src, k)
    seed = u.get("seed", stream_seed(name))
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise PanelError(f"{where}.seed: expected a non-negative integer of at most 2**63 - 1, got {seed!r}")
    base_gate = defaults.get("gate")
    if "gate" in u:
        gate = _gate(u["gate"], f"{where}.gate", base_gate if isinstance(base_gate, dict) else None)
    elif base_gate is not None:
        gate = _gate(base_gate, f"{source}: defaults.gate", None)
    else:
        gate = Gate()
    taste = u.get("taste", "")
    if not isinstance(taste, str):
        raise PanelError(f"{where}.taste: expected an import path, MODULE:FUNCTION or FILE.py:FUNCTION; got {taste!r}")
    if taste:
        kw["taste"] = _beside(taste, source)
        if "taste_weight" in u:
            kw["taste_weight"] = _number(u["taste_weight"], f"{where}.taste_weight", "weight")
    if "axes" not in u and not taste:
        raise PanelError(f"{where}.axes: missing (a table of measurement = {{target, weight, ...}}, or a taste)")
    axes_t = _table(u.get("axes", {}), f"{where}.axes")
    if not axes_t and not taste:
        raise PanelError(f"{where}.axes: a user needs at least one axis (or a taste)")
    axes = tuple(_axis(m, v, f"{where}.axes.{m}") for m, v in axes_t.items())
    try:
        return OracleUser(name=name, description=desc, axes=axes, gate=gate, seed=seed, **kw)
    except ValueError as exc:  # a rule the checks above do not cover
        raise PanelError(f"{where}: {exc}") from None


def _beside(taste: str, source: str) -> str:
    """A taste's ``FILE.py:FUNCTION`` with a relative file found beside the panel file."""
    where, _, attr = taste.rpartition(":")
    if where.endswith(".py") and not Path(where).is_absolute():
        near = Path(source).parent / where
        if near.is_file():
            return f"{near.resolve()}:{attr}"
    return taste


def parse_panel(data, source: str = "panel") -> list[OracleUser]:
    """Users from panel data (the parsed TOML/JSON), with errors naming ``source`` and the field."""
    data = _table(data, source)
    _no_unknown(data, TOP_FIELDS, source)
    if "title" in data and check_description(data["title"]):
        raise PanelError(f"{source}: title: {check_description(data['title'])}")
    defaults = _table(data.get("defaults", {}), f"{source}: defaults")
    _no_unknown(defaults, DEFAULT_FIELDS, f"{source}: defaults")
    users = data.get("users")
    if not isinstance(users, list) or not users:
        raise PanelError(f"{source}: users: required, a non-empty list of user tables ([[users]] in TOML)")
    out = [_user(u, defaults, f"{source}: users[{i}]", source) for i, u in enumerate(users)]
    dup = sorted(n for n, c in Counter(u.name for u in out).items() if c > 1)
    if dup:
        raise PanelError(f"{source}: users: duplicate name(s) {', '.join(map(repr, dup))}")
    return out


# --------------------------------------------------------------------------- writing

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if isinstance(v, int) else repr(float(v))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} to TOML")


def panel_to_toml(users: list[OracleUser], title: str | None = None) -> str:
    lines = ["# A panel of oracle users (oracles.panel); see oracles/panel.py for the format.", ""]
    if title:
        lines += [f"title = {_toml_value(title)}", ""]
    for u in users:
        d = u.to_dict()
        lines.append("[[users]]")
        for k in ("name", "description", "seed", "temperature", "mistake_rate", "both_threshold", *OFF):
            if k in d:  # a behaviour that is off is left out
                lines.append(f"{k} = {_toml_value(d[k])}")
        if d["gate"] is False:
            lines.append("gate = false")
        else:
            lines.append(f"gate = {_toml_value(d['gate'])}")
        for k in ("taste", "taste_weight"):
            if k in d:
                lines.append(f"{k} = {_toml_value(d[k])}")
        lines.append("[users.axes]")
        for m, a in d["axes"].items():
            lines.append(f"{m} = {_toml_value(a)}")
        lines.append("")
    return "\n".join(lines)


def save_panel(users: list[OracleUser], path, title: str | None = None) -> Path:
    """Write users to a ``.toml`` or ``.json`` panel file that :func:`load_panel` reads back."""
    path = Path(path)
    if path.suffix.lower() == ".toml":
        text = panel_to_toml(users, title)
    elif path.suffix.lower() == ".json":
        data = {"title": title} if title else {}
        data["users"] = [u.to_dict() for u in users]
        text = json.dumps(data, indent=2) + "\n"
    else:
        raise PanelError(f"{path}: a panel file must end in .toml or .json")
    path.write_text(text, encoding="utf-8")
    return path


def main(argv=None):
    ap = Parser(prog="python -m oracles.panel", description=__doc__.split("\n")[0])
    ap.add_argument("panel", nargs="?", help="panel file (default: the default ten users)")
    ap.add_argument("--dump", metavar="PATH", help="write the panel to PATH (.toml or .json) to edit")
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        users = load_panel(args.panel)
        for u in users:
            print(u.summary())
        if args.dump:
            print(f"wrote {save_panel(users, args.dump)}")


if __name__ == "__main__":
    main()

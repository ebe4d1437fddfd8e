"""Property tests (hypothesis) of the two parsers that read what people write: panel files
(``oracles.panel``) and config files and options (``sim.config``).  Whatever they are given,
they either load or raise their one error type (``PanelError``, ``ConfigError``): never another
exception, a hang, or a user whose utility is not finite."""
import argparse
import json
import math
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings, strategies as st

from hitl.config import HitlConfig
from oracles import style
from oracles.panel import PanelError, load_panel, parse_panel
from oracles.users import LIMITS
from sim.config import ConfigError, from_mapping, resolve
from studies.ten_users.cli import parse_configs
from studies.ten_users.config import StudyConfig

SETTINGS = settings(max_examples=150, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# numbers a person might write, and the ones an adversary would
wild = st.one_of(st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                 st.sampled_from([10**400, -10**400, 1e308, -1e308, 1e-320, 5e-324, -0.0, 2**63, True]))
scalars = st.one_of(st.none(), st.booleans(), wild, st.text(max_size=12))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                            st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                           max_leaves=12)


def mostly(good, bad):
    """``good`` three times in four, else ``bad``."""
    return st.one_of(good, good, good, bad)


def number(key):
    """A number in the range of ``key`` (oracles.users.LIMITS), its ends included."""
    lo, hi = LIMITS[key]
    return st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi))


@st.composite
def gates(draw):
    a, b = sorted([draw(number("gate.illegible")), draw(number("gate.confident"))])
    extra = draw(st.fixed_dictionaries({}, optional={k: number(f"gate.{k}") for k in ("weight", "typical_weight",
                                                                                       "atypical")}))
    return draw(st.sampled_from([False, True, {"illegible": a, "confident": b, **extra}]))


axes = st.dictionaries(st.sampled_from(list(style.NAMES)), st.fixed_dictionaries(
    {"target": number("target")}, optional={"weight": number("weight"), "scale": number("scale"),
                                            "units": st.sampled_from(["z", "raw"])}), min_size=1, max_size=4)
users = st.lists(st.fixed_dictionaries(
    {"name": st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}", fullmatch=True),
     "description": st.text(st.characters(codec="utf-8", categories=("L", "N", "P"), include_characters=" "),
                            min_size=1, max_size=60).filter(str.strip),
     "axes": axes},
    optional={"temperature": number("temperature"), "mistake_rate": number("mistake_rate"),
              "both_threshold": number("both_threshold"), "seed": st.integers(0, 2**63 - 1), "gate": gates()}),
    min_size=1, max_size=3, unique_by=lambda u: u["name"])
valid_panels = st.fixed_dictionaries({"users": users}, optional={
    "title": st.text(alphabet="abc", min_size=1, max_size=10),
    "defaults": st.fixed_dictionaries({}, optional={"temperature": number("temperature"),
                                                   "mistake_rate": number("mistake_rate"),
                                                   "both_threshold": number("both_threshold"), "gate": gates()})})
FIELDS = ("name", "description", "axes", "temperature", "mistake_rate", "both_threshold", "seed", "gate", "colour")


@st.composite
def near_valid_panels(draw):
    """A valid panel with one thing broken: a user's field, an axis's field, or the structure."""
    data = draw(valid_panels)
    user = draw(st.sampled_from(data["users"]))
    bad = draw(st.one_of(wild, scalars, json_values, st.sampled_from(
        ["A/B", " Ada", "a,b", "\x1b[31mRed", "", "é", "n" * 33, "two\nlines", "x" * 300])))
    where = draw(st.sampled_from(FIELDS + ("axis", "users", "defaults")))
    if where == "axis":
        axis = user["axes"][draw(st.sampled_from(sorted(user["axes"])))]
        axis[draw(st.sampled_from(["target", "weight", "scale", "units", "width"]))] = bad
    elif where in ("users", "defaults"):
        data[where] = bad
    else:
        user[where] = bad
    return data


@pytest.fixture(scope="module")
def images(mnist):
    """Writing to judge: real digits, blank and saturated images."""
    x = np.concatenate([mnist.of(3)[:6], np.zeros((2, 1, 28, 28), np.float32), np.ones((2, 1, 28, 28), np.float32)])
    return x.astype(np.float32)


def _finite_judgement(users, images):
    event(f"loaded {min(len(users), 2)}+ users")
    for u in users:
        utility = u.utility(images, 3)
        assert np.all(np.isfinite(utility)), (u, utility)
        p = u.answer_probabilities(images[:5], images[5:], 3)
        assert np.all(np.isfinite(p)) and np.allclose(p.sum(1), 1.0) and np.all(p >= 0), (u, p)


@SETTINGS
@given(data=valid_panels)
def test_every_panel_within_the_documented_ranges_loads_with_finite_utilities(images, data):
    _finite_judgement(parse_panel(data, source="p.toml"), images)


@SETTINGS
@given(data=st.one_of(near_valid_panels(), json_values))
@example(data={"users": [{"name": "Zoe", "description": "z", "temperature": 1e-320, "axes": {"slant": {
    "target": 0.0, "weight": 1e308}}}]})
@example(data={"users": [{"name": "Zoe", "description": "z", "seed": 10**400, "axes": {"slant": {"target": 10**400}}}]})
def test_any_panel_data_loads_or_raises_panel_error(images, data):
    try:
        users = parse_panel(data, source="p.toml")
    except PanelError as exc:
        assert str(exc).startswith("p.toml") and "\n" not in str(exc)
        return
    _finite_judgement(users, images)


@SETTINGS
@given(data=st.one_of(valid_panels, near_valid_panels()), suffix=st.sampled_from([".json", ".toml"]),
       junk=st.text(max_size=30))
def test_any_panel_file_loads_or_raises_panel_error(tmp_path_factory, images, data, suffix, junk):
    path = tmp_path_factory.mktemp("panel") / f"p{suffix}"
    text = json.dumps(data) if suffix == ".json" else junk  # a TOML panel of random text
    path.write_text(text, encoding="utf-8")
    try:
        users = load_panel(path)
    except PanelError as exc:
        assert str(path) in str(exc)
        return
    _finite_judgement(users, images)


@pytest.mark.slow
def test_a_panel_of_120000_users_loads_and_its_duplicates_are_found():
    """The duplicate-name check is linear: a huge panel is read in seconds, not hours."""
    users = [{"name": f"u{i}", "description": "d", "axes": {"slant": {"target": 0.0}}} for i in range(120_000)]
    assert len(parse_panel({"users": users})) == 120_000
    users.append({"name": "u7", "description": "d", "axes": {"slant": {"target": 0.0}}})
    with pytest.raises(PanelError, match="duplicate name.s. 'u7'"):
        parse_panel({"users": users})


# -- config files and options --------------------------------------------------------------------------
def _field_values(cls):
    """Per field: mostly a value of the field's type near its default, sometimes anything."""
    def near(f):
        d = f.default
        if isinstance(d, bool):
            good = st.one_of(st.booleans(), st.sampled_from(["true", "false", "yes", "0"]))
        elif isinstance(d, int):
            good = st.one_of(st.integers(0, 2 * d + 3), st.just(str(d)))
        elif isinstance(d, float):
            good = st.one_of(st.floats(0.0, 2 * d + 1.0), st.just(str(d)))
        else:
            good = st.one_of(st.just(d), st.text(max_size=8))
        return mostly(good, scalars)
    return {f.name: near(f) for f in fields(cls)}


def _mapping(cls, extra=("bogus",)):
    values = _field_values(cls)
    keys = st.lists(mostly(st.sampled_from(sorted(values)), st.sampled_from(list(extra))), max_size=5, unique=True)
    return keys.flatmap(lambda ks: st.fixed_dictionaries({k: values.get(k, scalars) for k in ks}))


def _is_valid(cfg) -> None:
    """Every field of its declared type, every float finite, and the config's own rules hold."""
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        assert type(v) is {"int": int, "float": float, "str": str, "bool": bool}[f.type], (f.name, v)
        assert f.type != "float" or math.isfinite(v), (f.name, v)


HITL_FIELDS = [f.name for f in fields(HitlConfig)]


@SETTINGS
@given(mapping=_mapping(HitlConfig, ("Tt", "bogus")))
def test_any_mapping_gives_a_valid_hitl_config_or_a_config_error(mapping):
    try:
        cfg = from_mapping(HitlConfig, mapping)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    event("valid")
    _is_valid(cfg)
    cfg.validate()


@SETTINGS
@given(study=_mapping(StudyConfig, ("studdy",)), hitl=_mapping(HitlConfig),
       other=mostly(st.just({}), st.dictionaries(st.sampled_from(["studdy", "hitl", "study", "x"]), json_values,
                                                 max_size=2)),
       options=st.dictionaries(st.sampled_from(["T", "lr_G", "d_steps", "diversity", "selection"]),
                               st.text(max_size=6), max_size=3))
def test_any_config_file_and_options_give_valid_settings_or_a_config_error(tmp_path_factory, study, hitl, other,
                                                                           options):
    path = tmp_path_factory.mktemp("cfg") / "study.json"
    path.write_text(json.dumps({"study": study, "hitl": hitl, **other}))
    ns = {f.name: None for f in fields(StudyConfig)}
    ns.update({f"hitl-{f.name}": None for f in fields(HitlConfig)})
    ns.update({f"hitl-{k}": v for k, v in options.items()})
    try:
        s, h = parse_configs(argparse.Namespace(config=str(path), **ns))
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    event("valid")
    _is_valid(s)
    _is_valid(h)


@SETTINGS
@given(options=st.dictionaries(st.sampled_from(HITL_FIELDS), st.text(max_size=10), max_size=5))
def test_any_command_line_gives_a_valid_hitl_config_or_a_config_error(options):
    args = argparse.Namespace(config=None, **{f: options.get(f) for f in HITL_FIELDS})
    try:
        cfg = resolve(HitlConfig, args, section="hitl")
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    _is_valid(cfg)

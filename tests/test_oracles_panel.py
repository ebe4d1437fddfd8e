"""Panels: the default ten users as data, loading TOML/JSON, clear errors for malformed files."""
import json
from importlib import resources

import pytest

from oracles import OracleUser, PanelError, load_panel, save_panel
from oracles import style
from oracles.panel import DEFAULT_PANEL, main, parse_panel


def test_default_panel_has_ten_distinct_users_described_in_one_line():
    users = load_panel()
    assert len(users) == 10
    assert len({u.name for u in users}) == 10
    assert len({u.seed for u in users}) == 10
    axes_sets = set()
    for u in users:
        assert isinstance(u, OracleUser) and u.gated
        assert u.description.strip() and "\n" not in u.description
        assert len(u.axes) >= 2
        assert all(a.measure in style.MEASUREMENTS for a in u.axes)
        strong = tuple(sorted((a.measure, a.target) for a in u.axes if a.weight >= 2))
        axes_sets.add(strong or tuple(sorted((a.measure, a.target) for a in u.axes)))
    assert len(axes_sets) == 10  # no two users hold the same strong tastes


def test_default_panel_ships_as_package_data():
    text = resources.files("oracles.panels").joinpath("default.toml").read_text(encoding="utf-8")
    assert "[[users]]" in text and DEFAULT_PANEL.is_file()


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_saved_panel_loads_back_equal(tmp_path, suffix):
    users = load_panel()
    path = save_panel(users, tmp_path / f"panel{suffix}", title="copy")
    assert load_panel(path) == users


def test_cli_lists_and_dumps_the_panel(tmp_path, capsys):
    main(["--dump", str(tmp_path / "mine.toml")])
    out = capsys.readouterr().out
    assert out.count("\n") == 11 and out.startswith("Ada: formal")
    assert load_panel(tmp_path / "mine.toml") == load_panel()


def test_defaults_apply_and_users_override_them():
    users = parse_panel({
        "defaults": {"temperature": 2.0, "gate": {"weight": 1.0}},
        "users": [
            {"name": "A", "description": "a", "axes": {"slant": {"target": 10, "units": "raw", "scale": 5}}},
            {"name": "B", "description": "b", "temperature": 0.5, "gate": False,
             "axes": {"thickness": {"target": 1.5, "weight": 2}}},
        ],
    })
    a, b = users
    assert a.temperature == 2.0 and a.gate.weight == 1.0 and a.gate.illegible == 0.5
    assert b.temperature == 0.5 and b.gate is None
    assert a.axes[0].units == "raw" and b.axes[0].units == "z" and b.axes[0].scale == 1.0
    assert a.seed != b.seed  # default seeds come from the names (stream_seed)


def good_user(**over):
    u = {"name": "Zoe", "description": "test user", "axes": {"slant": {"target": 0.0}}}
    u.update(over)
    return u


@pytest.mark.parametrize("data, message", [
    ({}, "p.toml: users: required"),
    ({"users": []}, "p.toml: users: required"),
    ({"users": [good_user()], "colour": 1}, "p.toml: unknown field(s) 'colour'"),
    ({"users": [good_user(name="")]}, "users[0].name: required"),
    ({"users": [good_user(description="two\nlines")]},
     "users[0] ('Zoe').description: required, one line of printable text"),
    ({"users": [good_user(temprature=1.0)]}, "users[0] ('Zoe'): unknown field(s) 'temprature'"),
    ({"users": [good_user(temperature=0)]},
     "users[0] ('Zoe').temperature: must be a finite number in [0.001, 1000], got 0"),
    ({"users": [good_user(mistake_rate="often")]}, "('Zoe').mistake_rate: expected a number, got 'often'"),
    ({"users": [good_user(seed=-3)]}, "('Zoe').seed: expected a non-negative integer of at most 2**63 - 1, got -3"),
    ({"users": [good_user(axes={})]}, "('Zoe').axes: a user needs at least one axis"),
    ({"users": [good_user(axes={"beauty": {"target": 1}})]}, "('Zoe').axes.beauty: unknown measurement 'beauty'"),
    ({"users": [good_user(axes={"slant": {"weight": 1}})]}, "('Zoe').axes.slant.target: missing"),
    ({"users": [good_user(axes={"thickness": {"target": 1, "weight": "heavy"}})]},
     "('Zoe').axes.thickness.weight: expected a number, got 'heavy'"),
    ({"users": [good_user(axes={"slant": {"target": 1, "scale": -2}})]},
     "('Zoe').axes.slant.scale: must be a finite number in [0.001, 1000], got -2"),
    ({"users": [good_user(axes={"slant": {"target": 1, "units": "deg"}})]}, "('Zoe').axes.slant.units: must be one of"),
    ({"users": [good_user(gate={"illegible": 0.9, "confident": 0.5})]}, "('Zoe').gate: need 0 < illegible"),
    ({"users": [good_user(gate={"strictness": 2})]}, "('Zoe').gate: unknown field(s) 'strictness'"),
    ({"users": [good_user(gate={"weight": True})]}, "('Zoe').gate.weight: expected a number, got True"),
    ({"users": [good_user(), good_user()]}, "users: duplicate name(s) 'Zoe'"),
    ({"defaults": {"name": "x"}, "users": [good_user()]}, "defaults: unknown field(s) 'name'"),
    ({"defaults": {"temperature": "hot"}, "users": [good_user()]}, "defaults.temperature: expected a number"),
])
def test_malformed_panel_data_names_the_field(data, message):
    with pytest.raises(PanelError) as err:
        parse_panel(data, source="p.toml")
    assert message in str(err.value), str(err.value)
    assert "p.toml" in str(err.value)


def test_malformed_files_name_the_file_and_problem(tmp_path):
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[[users]]\nname = 'A\n")
    with pytest.raises(PanelError, match="bad.toml: not valid TOML"):
        load_panel(bad_toml)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"users": [}')
    with pytest.raises(PanelError, match="bad.json: not valid JSON"):
        load_panel(bad_json)
    with pytest.raises(PanelError, match="panel file not found"):
        load_panel(tmp_path / "missing.toml")
    other = tmp_path / "panel.yaml"
    other.write_text("users: []")
    with pytest.raises(PanelError, match="must end in .toml or .json"):
        load_panel(other)
    typo = tmp_path / "typo.json"
    typo.write_text(json.dumps({"users": [good_user(axes={"slant": {"target": "upright"}})]}))
    with pytest.raises(PanelError, match=r"typo.json: users\[0\] \('Zoe'\)\.axes\.slant\.target: expected a number"):
        load_panel(typo)


def test_the_unseen_panel_is_ten_other_users_with_a_near_indifferent_one():
    """oracles/panels/unseen.toml: the second panel that claims are checked on (never tuned on)."""
    from pathlib import Path

    import oracles
    from oracles import load_panel

    unseen = load_panel(Path(oracles.__file__).parent / "panels" / "unseen.toml")
    default = load_panel()
    assert len(unseen) == 10 and not {u.name for u in unseen} & {u.name for u in default}
    quinn = next(u for u in unseen if u.name == "Quinn")
    assert sum(a.weight for a in quinn.axes) < 0.1 * min(sum(a.weight for a in u.axes) for u in default)

"""Parts plugged in from outside the package by import path: a rater's taste, a preference model
and a pair-selection rule (``examples/``), run from a folder outside the repository; and every
wrong path refused in one line before any work."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hitl.config import HitlConfig
from sim.config import ConfigError
from sim.plugins import load_plugin

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def outside(tmp_path, monkeypatch):
    """``examples/`` copied to a folder outside the repository, the working directory."""
    where = tmp_path / "lab"
    shutil.copytree(ROOT / "examples", where)
    monkeypatch.chdir(where)
    return where


def test_a_wrong_import_path_is_one_clear_error(outside):
    (outside / "broken.py").write_text("raise RuntimeError('half-written')\n")
    (outside / "things.py").write_text("NOT_CALLABLE = 3\n")
    import re
    import sys

    sys.path.insert(0, str(outside))
    try:
        cases = [("nocolon", "expected MODULE:NAME or FILE.py:NAME"),
                 ("no_such_module_xyz:f", "no module 'no_such_module_xyz'"),
                 ("missing.py:f", "missing.py: no such file"),
                 ("things:absent", "things has no 'absent'"),
                 ("things:NOT_CALLABLE", "NOT_CALLABLE is not callable"),
                 ("broken:f", "importing broken failed: RuntimeError: half-written")]
        for spec, message in cases:
            with pytest.raises(ConfigError, match="a rule " + re.escape(repr(spec))) as exc:
                load_plugin(spec, "a rule")
            assert message in str(exc.value), (spec, str(exc.value))
    finally:
        sys.path.remove(str(outside))
    with pytest.raises(ConfigError, match="pair-selection rule 'things.py:absent'"):
        HitlConfig(selection="things.py:absent")  # refused as the settings are made
    with pytest.raises(ConfigError, match="selection must be one of random, active or MODULE:RULE"):
        HitlConfig(selection="activ")


def test_a_taste_from_outside_judges_the_images(outside):
    from oracles.panel import load_panel
    from oracles.users import OracleUser

    toph, lean = load_panel(outside / "panel.toml")
    assert toph.taste.endswith("top_heavy.py:ink_on_top") and Path(toph.taste.rsplit(":", 1)[0]).is_absolute()
    top, bottom = np.zeros((2, 28, 28), np.float32), np.zeros((2, 28, 28), np.float32)
    top[:, 4:12, 10:18], bottom[:, 16:24, 10:18] = 1.0, 1.0
    gateless = OracleUser("T", "taste alone", axes=(), gate=None, taste=toph.taste)
    assert (gateless.utility(top, 7) > gateless.utility(bottom, 7)).all()
    assert gateless.win_rate(top, bottom, 7) == 1.0
    bad = outside / "bad_taste.py"
    bad.write_text("def two(images, numerals):\n    return [1.0, 2.0, 3.0]\n")
    wrong = OracleUser("W", "a taste of the wrong shape", axes=(), gate=None, taste=f"{bad}:two")
    with pytest.raises(ValueError, match="expected 2 finite numbers, one per image"):
        wrong.utility(top, 7)
    with pytest.raises(ConfigError, match="user N's taste 'nowhere_xyz:f': no module 'nowhere_xyz'"):
        OracleUser("N", "a taste that does not import", axes=(), gate=None, taste="nowhere_xyz:f")


def test_a_rule_that_returns_bad_pairs_is_refused(outside):
    from hitl.selection import select_pairs

    (outside / "lazy.py").write_text("def same(n, k, rng, scores):\n    return [[0, 0]] * k\n")
    with pytest.raises(ValueError, match="lazy.py:same: the 8 indices must be distinct"):
        select_pairs("lazy.py:same", 16, 4, np.random.default_rng(0), None)
    pairs = select_pairs("closest_pairs.py:closest", 16, 4, np.random.default_rng(0),
                         __import__("torch").randn(3, 16))
    assert pairs.shape == (4, 2) and len(set(pairs.ravel())) == 8


def test_a_study_runs_with_a_taste_a_model_and_a_rule_from_outside(outside, capsys):
    """The three examples in one small study through the command line: it trains, evaluates and
    reports; the study's identity names the plug-ins (a resume with others is refused)."""
    from studies.ten_users.cli import main

    argv = ["--panel", "panel.toml", "--numerals", "7", "--seeds", "0,1", "--samples", "32",
            "--efficiency-users", "0", "--permutations", "20", "--progress", "false", "--workers", "1",
            "--groups", "1", "--h-model", "pooled_bt.py:factory", "--hitl-selection", "closest_pairs.py:closest",
            "--hitl-T", "12", "--hitl-H", "5", "--hitl-S", "2", "--hitl-K", "4", "--hitl-N", "16",
            "--out", "study"]
    main(argv)
    f = json.loads((outside / "study" / "findings.json").read_text())
    assert set(f["win_rate_vs_nopref"]) == {"Toph", "Lean"}
    answers = [n for run, n in f["answers"].items() if not run.startswith("nopref")]
    assert len(answers) == 4 and answers == [3 * 4] * 4  # rounds at i = 6, 8, 10, K = 4 pairs each
    assert all(0.0 <= f["h_accuracy"][u] <= 1.0 for u in ("Toph", "Lean"))  # the plug-in H, scored
    ident = json.loads((outside / "study" / "study.json").read_text())
    assert ident["study"]["h_model"] == "pooled_bt.py:factory"
    assert ident["hitl"]["selection"] == "closest_pairs.py:closest"
    assert "Toph" in (outside / "study" / "report.md").read_text()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:  # the same folder with another model: another study
        main([a if a != "pooled_bt.py:factory" else "descriptors" for a in argv])
    assert exc.value.code == 2 and "holds a study with other settings" in capsys.readouterr().err

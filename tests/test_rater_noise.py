"""The robustness study's set-up (``studies.rater_noise``): levels, what each sets on a user, its
refusals before any work, and the report from its rows.  (The study itself trains reduced
ten-user studies: minutes, so it is run by hand; README has a measured grid.)"""
import csv

import numpy as np
import pytest

from oracles import load_panel
from sim.config import ConfigError
from studies.rater_noise import BEHAVIOURS, RaterNoiseConfig, main, metrics, with_behaviour, write_report


def test_each_behaviour_sets_what_the_table_says():
    ada = load_panel()[0]
    assert with_behaviour(ada, "position_bias", 0.3).position_bias == 0.3
    tired = with_behaviour(ada, "fatigue", 0.5)
    assert (tired.fatigue, tired.fatigue_neither) == (0.5, 0.25)
    drifting = with_behaviour(ada, "drift", 2.0)
    assert [a.drift for a in drifting.axes] == [2.0 * a.scale for a in ada.axes]
    assert with_behaviour(ada, "inconsistency", 0.1).inconsistency == 0.1
    assert with_behaviour(ada, "skip", 1.0).skip_threshold == 1.0
    for b in BEHAVIOURS:  # everything else as it was
        changed = with_behaviour(ada, b, 0.2)
        assert (changed.name, changed.seed, changed.temperature, changed.mistake_rate) == (
            ada.name, ada.seed, ada.temperature, ada.mistake_rate)


@pytest.mark.parametrize("kw, message", [
    ({"behaviours": "position_bias,mood"}, "behaviours: unknown mood"),
    ({"position_bias": "0.3,1.5"}, "--position-bias: levels must be non-zero numbers in [-0.999, 0.999]"),
    ({"inconsistency": "0"}, "(0 is the baseline)"),
    ({"fatigue": "a lot"}, "--fatigue: levels must be comma-separated numbers"),
    ({"users": "Ada"}, "the divergence ratio needs at least two users"),
    ({"numerals": "3,11"}, "numerals must be distinct integers 0-9"),
])
def test_bad_options_are_refused_naming_them(kw, message):
    with pytest.raises(ConfigError, match=__import__("re").escape(message)):
        RaterNoiseConfig(**kw)


def test_the_command_refuses_an_unknown_user_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--users", "Ada,Zed", "--out", str(tmp_path / "rn"), "--progress", "false"])
    assert exc.value.code == 2 and "unknown user(s) Zed" in capsys.readouterr().err
    assert not (tmp_path / "rn" / "baseline" / "comparisons.sqlite").exists()


def test_the_report_plots_every_metric_against_the_level(tmp_path):
    cfg = RaterNoiseConfig(behaviours="position_bias,skip", position_bias="0.6", skip="1", out=str(tmp_path))
    findings = {"win_rate_vs_nopref": {"Ada": 0.8, "Ben": 0.6}, "h_accuracy": {"Ada": 0.7, "Ben": float("nan")},
                "divergence_ratio": 1.5}
    m = metrics(findings)
    assert m == {"win_rate": pytest.approx(0.7), "h_agreement": 0.7, "divergence_ratio": 1.5}
    rows = [{"behaviour": "baseline", "level": 0.0, **m, "seconds": 1.0},
            {"behaviour": "position_bias", "level": 0.6, "win_rate": 0.6, "h_agreement": 0.65,
             "divergence_ratio": 1.2, "seconds": 1.0},
            {"behaviour": "skip", "level": 1.0, "win_rate": 0.5, "h_agreement": 0.6, "divergence_ratio": 1.1,
             "seconds": 1.0}]
    write_report(cfg, rows, 3.0)
    table = list(csv.reader(open(tmp_path / "rater_noise.csv")))
    assert table[0][:5] == ["behaviour", "level", "win_rate", "h_agreement", "divergence_ratio"]
    assert [r[0] for r in table[1:]] == ["baseline", "position_bias", "skip"]
    assert np.isclose(float(table[2][2]), 0.6)
    assert (tmp_path / "rater_noise.png").stat().st_size > 10_000
    assert "| position_bias | 0.60 | 0.60 | 0.65 | 1.20 |" in (tmp_path / "report.md").read_text()

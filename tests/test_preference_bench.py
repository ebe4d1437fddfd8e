"""The offline preference benchmark (issue 16): exact values for the reference models (told the
utility: agreement 1; constant: 0.5, log loss ln 2), a learning model above chance with fixed
seeds, and clear errors for a foreign, corrupt or unmatched log before any work."""
import math
import sqlite3

import numpy as np
import pytest

from hitl.config import HitlConfig
from hitl.feedback import Query
from hitl.log import ComparisonLog, LoggedSource
from oracles import load_panel
from sim.datasets import mnist_5k
from studies import preference_bench as pb

USERS = {u.name: u for u in load_panel(None)}


def _log(path, users=("Ada", "Gus"), numeral=3, rounds=6, K=10):
    """Oracle answers to pairs of MNIST 3s: one run per user, ``rounds`` rounds of K pairs."""
    digits = mnist_5k().of(numeral)
    rng = np.random.default_rng(0)
    with ComparisonLog(path) as log:
        for name in users:
            src = LoggedSource(USERS[name], log)
            for it in range(rounds):
                pick = rng.choice(len(digits), 2 * K, replace=False)
                src.answer_batch([Query(digits[pick[2 * k]], digits[pick[2 * k + 1]], name, numeral, 10 * it,
                                        f"{name}/{numeral}/s0", k) for k in range(K)])
    return path


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    return _log(tmp_path_factory.mktemp("bench") / "comparisons.sqlite")


def test_reference_models_score_exactly_what_they_must(log_path):
    runs = pb.load_answers(log_path)
    assert [r.run for r in runs] == ["Ada/3/s0", "Gus/3/s0"] and all(len(r) == 60 for r in runs)
    oracles = pb.panel_oracles(runs)
    rows = pb.benchmark(runs, ["utility", "constant"], HitlConfig(), oracles, every=4)
    utility = [r for r in rows if r["model"] == "utility"]
    constant = [r for r in rows if r["model"] == "constant"]
    for r in utility:  # told the true utility: every pair the oracle decides ordered right
        assert r["oracle_pairs"] > 0 and r["agreement"] == 1.0 and r["agreement_any"] == 1.0
        assert r["held"] == 15 and r["train"] <= 45
    for r in constant:  # every pair a tie: half agreement, P = 1/2
        assert r["agreement"] == 0.5 and r["accuracy"] == 0.5
        assert r["log_loss"] == pytest.approx(math.log(2), abs=1e-9) and r["brier"] == pytest.approx(0.25)
    # the rater's own agreement with its utility is the same whatever the model
    assert [r["rater_agreement"] for r in utility] == [r["rater_agreement"] for r in constant]
    assert all(0.5 < r["rater_agreement"] <= 1.0 for r in utility)


def test_calibration_in_closed_form():
    c = pb.calibration(np.array([0.9, 0.9, 0.2, 0.2]), np.array([True, False, False, False]))
    assert c["brier"] == pytest.approx((0.01 + 0.81 + 0.04 + 0.04) / 4)
    assert c["log_loss"] == pytest.approx(-(math.log(0.9) + math.log(0.1) + 2 * math.log(0.8)) / 4)
    # bins: {0.9: observed 0.5}, {0.2: observed 0}: |0.9 - 0.5| / 2 + |0.2 - 0| / 2
    assert c["ece"] == pytest.approx(0.3)


def test_a_descriptor_model_learns_its_user_from_45_answers(log_path):
    runs = pb.load_answers(log_path)
    rows = pb.benchmark(runs, ["descriptors"], HitlConfig(), pb.panel_oracles(runs), every=4)
    assert np.mean([r["agreement"] for r in rows]) > 0.65  # measured 0.83 (0.93, 0.73) on this log


def test_the_command_writes_its_tables(log_path, tmp_path, capsys):
    assert pb.main(["--log", str(log_path), "--models", "constant,utility", "--out", str(tmp_path / "o")]) == 0
    md = (tmp_path / "o" / "preference_bench.md").read_text()
    assert "| utility | 2 |" in md and "| constant | 2 |" in md
    csv = (tmp_path / "o" / "preference_bench.csv").read_text().splitlines()
    assert len(csv) == 1 + 4 and csv[0].startswith("model,run,user,numeral")


def _error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as e:
        pb.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    return err


def test_bad_input_gets_one_clear_line(log_path, tmp_path, capsys):
    assert "unknown model(s) nope" in _error(capsys, ["--log", str(log_path), "--models", "cnn,nope"])
    foreign = tmp_path / "notes.sqlite"
    foreign.write_text("not a database")
    assert "not a SQLite database" in _error(capsys, ["--log", str(foreign)])
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    assert "not a comparison log" in _error(capsys, ["--log", str(other)])
    assert "no comparison log" in _error(capsys, ["--log", str(tmp_path / "missing.sqlite")])
    assert "no answers of user(s) Zed" in _error(capsys, ["--log", str(log_path), "--users", "Zed"])
    assert "no run of the log matches" in _error(capsys, ["--log", str(log_path), "--runs", "Hana/*"])


def test_an_edited_answer_is_named_before_any_training(tmp_path, capsys):
    path = _log(tmp_path / "c.sqlite", users=("Ada",), rounds=2)
    con = sqlite3.connect(path)
    con.execute("UPDATE answers SET answer = CASE answer WHEN 'left' THEN 'right' ELSE 'left' END, "
                "mu = CASE answer WHEN 'left' THEN 0.0 ELSE 1.0 END WHERE id = 7")  # the answer flipped
    con.commit()
    con.close()
    err = _error(capsys, ["--log", str(path)])
    assert "row 7" in err


def test_an_mnist_pairs_log_has_the_studys_answers_per_run(tmp_path):
    path = pb.mnist_log(tmp_path / "m.sqlite", numerals=(7,), rounds=3, K=4)
    runs = pb.load_answers(path)
    assert len(runs) == 10 and {r.run for r in runs} == {f"{u}/7/mnist" for u in USERS}
    assert all(len(r) == 12 and r.sources == ("oracle",) for r in runs)
    with pytest.raises(pb.UserError, match="exists"):
        pb.mnist_log(path)

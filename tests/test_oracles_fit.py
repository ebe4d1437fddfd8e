"""A person cloned into an oracle: the maximum-likelihood fit (``oracles.fit``) and the log's
command (``python -m studies.clone``).

The oracle whose answers are fitted holds two z-unit axes at temperature 1 (the fit's own
parameterisation: only ``w / T`` is identified), a mistake rate and a position bias, and
answers 2,400 pairs of MNIST digits (a fixed seed).  The tolerance on each recovered number is
four standard errors of the observed information at the optimum, which shrink as
``1 / sqrt(answers)``; the test also holds those errors small enough to mean something."""
import sqlite3

import numpy as np
import pytest

from hitl.feedback import Query
from hitl.log import ComparisonLog, LoggedSource
from oracles import Axis, OracleUser, load_panel
from oracles.fit import PER_PARAMETER, Comparisons, FitError, agreement, clone, fit_user, split
from studies.clone import main

TRUE = {"thickness": (1.5, 3.0), "contrast": (-0.5, 2.0)}  # measure: (target, weight)
PAIRS = 2400


def cleo(**kw):
    args = dict(name="Cleo", description="bold, even strokes", axes=tuple(Axis(m, t, w) for m, (t, w) in TRUE.items()),
                mistake_rate=0.05, position_bias=0.2, seed=5)
    args.update(kw)
    return OracleUser(**args)


@pytest.fixture(scope="module")
def pairs(mnist):
    """Pairs of digits of one numeral each, numerals at random (fixed seed); quantised as shown."""
    rng = np.random.default_rng(0)
    x = np.round(mnist.images[:, 0] * 255) / 255
    nums = rng.integers(0, 10, PAIRS)
    by = {k: np.flatnonzero(mnist.labels == k) for k in range(10)}
    a = np.array([rng.choice(by[k]) for k in nums])
    b = np.array([rng.choice(by[k]) for k in nums])
    return x[a].astype(np.float32), x[b].astype(np.float32), nums


def queries(pairs, user="Cleo", n=PAIRS):
    left, right, nums = pairs
    return [Query(left[i], right[i], user, int(nums[i]), iteration=i // 10, run=f"{user}/fit", index=i % 10,
                  number=i + 1) for i in range(n)]


@pytest.fixture(scope="module")
def answered(pairs):
    user = cleo()
    return user, Comparisons(*pairs, user.answer_batch(queries(pairs)))


@pytest.fixture(scope="module")
def cloned(answered):
    return clone(answered[1], "Cleo", held_out=0.25, seed=0)


def test_fitting_an_oracles_answers_recovers_its_parameters(answered, cloned):
    user, _ = answered
    fit = cloned.fit
    for m, (t, w) in TRUE.items():
        assert 0 < fit.target_se[m] < 0.1 and 0 < fit.weight_se[m] < 0.5, (m, fit.target_se[m], fit.weight_se[m])
        assert abs(fit.targets[m] - t) < 4 * fit.target_se[m], (m, fit.targets[m], fit.target_se[m])
        assert abs(fit.weights[m] - w) < 4 * fit.weight_se[m], (m, fit.weights[m], fit.weight_se[m])
    for m in fit.weights:  # every other axis dropped, or its weight within 4 errors of 0
        if m not in TRUE:
            assert fit.weights[m] == 0.0 or fit.weights[m] < 4 * fit.weight_se[m], (m, fit.weights[m])
    assert abs(fit.mistake_rate - user.mistake_rate) < 4 * fit.mistake_se
    assert abs(fit.position_bias - user.position_bias) < 4 * fit.position_bias_se < 0.3
    # the clone is a panel user that answers
    assert fit.user.temperature == 1.0 and {a.measure for a in fit.user.axes} >= set(TRUE)
    assert abs(fit.user.both_threshold - 0.1) < 0.05  # the oracle says Both at gaps of 0.1 or less


def test_held_out_agreement_is_the_oracles_own(answered, cloned):
    """The clone predicts held-out answers as well as the oracle predicts its own (within 0.03)."""
    user, c = answered
    _, test = split(len(c), 0.25, seed=0)
    own = agreement(user, c.subset(test))
    assert cloned.held_out.answers == own.answers > 500
    assert abs(cloned.held_out.share - own.share) < 0.03, (cloned.held_out, own)
    assert cloned.held_out.better_than_chance and "better than chance" in cloned.verdict()
    assert cloned.held_out.low < cloned.held_out.share < cloned.held_out.high


def test_random_answers_agree_at_chance_and_it_says_so(pairs):
    rng = np.random.default_rng(11)
    c = Comparisons(*pairs, list(rng.choice(["left", "right"], PAIRS)))
    result = clone(c, "Rand", held_out=0.25, seed=0)
    assert result.held_out.low <= 0.5 <= result.held_out.high
    assert abs(result.held_out.share - 0.5) < 0.06
    assert "no better than chance" in result.verdict()


def test_too_few_answers_is_refused_naming_the_count(answered):
    _, c = answered
    need = PER_PARAMETER * 16
    with pytest.raises(FitError, match=rf"Cleo: \d+ Left/Right answers between legible images; a fit of 16 "
                                       rf"numbers needs at least {need}"):
        fit_user(c.subset(np.arange(need - 10)), "Cleo")


# ------------------------------------------------------------------ the command on a log

@pytest.fixture(scope="module")
def log_path(tmp_path_factory, pairs):
    """A log as a study writes it: two oracles' answers through the logging wrapper."""
    path = tmp_path_factory.mktemp("clone") / "answers.sqlite"
    with ComparisonLog(path, settings={"test": "clone"}) as log:
        LoggedSource(cleo(), log).answer_batch(queries(pairs, n=600))
        ben = load_panel()[1]
        LoggedSource(ben, log).answer_batch(queries(pairs, user="Ben", n=30))
    return path


def run_cli(capsys, *argv):
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    return exc.value.code, capsys.readouterr()


def test_the_command_writes_a_panel_the_study_takes(log_path, tmp_path, capsys):
    out = tmp_path / "cleo.toml"
    main(["--log", str(log_path), "--user", "Cleo", "--out", str(out)])
    text = capsys.readouterr().out
    assert "630 answers, the chain is intact" in text
    assert "Cleo: 600 answers" in text and "held-out agreement" in text and "better than chance" in text
    (user,) = load_panel(out)
    assert user.name == "Cleo" and {a.measure for a in user.axes} >= set(TRUE)
    from studies.ten_users.cli import select_users
    from studies.ten_users.config import StudyConfig

    assert [u.name for u in select_users(StudyConfig(panel=str(out)))] == ["Cleo"]


def test_a_user_not_in_the_log_is_refused_naming_who_is(log_path, tmp_path, capsys):
    code, err = run_cli(capsys, "--log", str(log_path), "--user", "Zed", "--out", str(tmp_path / "z.toml"))
    assert code == 2 and "user(s) Zed not in" in err.err and "answers of: Cleo, Ben" in err.err
    assert len(err.err.strip().splitlines()) == 1 and not (tmp_path / "z.toml").exists()


def test_too_few_answers_in_the_log_is_refused(log_path, tmp_path, capsys):
    code, err = run_cli(capsys, "--log", str(log_path), "--user", "Ben", "--out", str(tmp_path / "b.toml"))  # 30
    assert code == 2 and "Ben: " in err.err and "needs at least 48" in err.err
    # a panel of every user of the log skips the users it cannot fit, and says so
    main(["--log", str(log_path), "--out", str(tmp_path / "all.json")])
    assert "Ben: skipped: Ben: " in capsys.readouterr().out
    assert [u.name for u in load_panel(tmp_path / "all.json")] == ["Cleo"]


def test_a_corrupt_or_edited_log_is_refused(log_path, tmp_path, capsys):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database at all" * 100)
    code, err = run_cli(capsys, "--log", str(junk), "--user", "Cleo", "--out", str(tmp_path / "j.toml"))
    assert code == 2 and str(junk) in err.err and len(err.err.strip().splitlines()) == 1
    edited = tmp_path / "edited.sqlite"
    edited.write_bytes(log_path.read_bytes())
    with sqlite3.connect(edited) as db:
        db.execute("UPDATE answers SET answer = 'left' WHERE id = 7 AND answer != 'left'")
        db.execute("UPDATE answers SET answer = 'right' WHERE id = 7 AND answer = 'left' AND mu IS NULL")
        db.execute("UPDATE answers SET mu = 0.25 WHERE id = 8")
    code, err = run_cli(capsys, "--log", str(edited), "--user", "Cleo", "--out", str(tmp_path / "e.toml"))
    assert code == 2 and "row" in err.err and not (tmp_path / "e.toml").exists()
    code, err = run_cli(capsys, "--log", str(tmp_path / "none.sqlite"), "--user", "Cleo",
                        "--out", str(tmp_path / "n.toml"))
    assert code == 2 and "no comparison log" in err.err

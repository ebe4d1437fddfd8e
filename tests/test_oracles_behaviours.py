"""Human-like answer behaviours of the oracle users (``oracles.users``), each measured from
simulated answers against its configured value.

Tolerances are four binomial standard errors of the measured share (``4 sqrt(p (1 - p) / n)``)
unless a value is exact: a fixed-seed draw beyond that fails the test."""
import dataclasses
import math
import re

import numpy as np
import pytest

from hitl.feedback import Query
from oracles import Axis, OracleUser, PanelError
from oracles.panel import load_panel, parse_panel, save_panel
from oracles.users import ANSWERS
from sim.datasets import stratified_split


@pytest.fixture(scope="module")
def pool(mnist):
    """Numeral-1 digits sorted by the italic user's utility (a spread of slants)."""
    x = mnist.of(1)
    u = italic_user().utility(x, 1)
    return x[np.argsort(u)]


def italic_user(**kw) -> OracleUser:
    """One raw axis, no gate: utility = -(sqrt(1 + ((slant - 20) / 10)^2) - 1)."""
    args = dict(name="Tess", description="test: italic", gate=None, seed=7, both_threshold=0.0,
                axes=(Axis("slant", target=20.0, scale=10.0, units="raw", weight=1.0),))
    args.update(kw)
    return OracleUser(**args)


def ask(user, left, right, run="r", numbers=None):
    qs = [Query(left[i], right[i], user.name, 1, iteration=i // 10, run=run, index=i % 10,
                number=0 if numbers is None else int(numbers[i])) for i in range(len(left))]
    return np.array([a.value for a in user.answer_batch(qs)])


def tolerance(p, n):
    return 4.0 * math.sqrt(max(p * (1 - p), 1e-4) / n)


def test_every_behaviour_off_gives_the_bradley_terry_answers(mnist):
    """Off (the defaults) is the model without behaviours: Left iff the draw < (1 - m) P + m / 2."""
    users = load_panel()
    x = stratified_split(mnist, 0.2, seed=0)[1].of(3)
    a, b = x[:50], x[50:100]
    for u in users[:4]:
        off = dataclasses.replace(u, position_bias=0.0, fatigue=0.0, fatigue_neither=0.0, inconsistency=None,
                                  skip_threshold=0.0)
        qs = [Query(a[i], b[i], u.name, 3, iteration=5, run="x", index=i, number=i + 1) for i in range(50)]
        p = u.answer_probabilities(a, b, 3)
        draws = np.array([u.draw(q) for q in qs])
        expected = np.where(p[:, 3] == 1, 3, np.where(p[:, 2] == 1, 2, np.where(draws < p[:, 0], 0, 1)))
        assert u.answer_batch(qs) == off.answer_batch(qs) == [ANSWERS[i] for i in expected]


def test_position_bias_from_left_and_right_rates_on_equal_pairs(pool):
    """Pairs of neighbouring utility, each shown both ways: the share of Left is (1 + (1 - m) b) / 2."""
    b, m = 0.4, 0.1
    user = italic_user(position_bias=b, mistake_rate=m)
    left, right = pool[0:-1:2], pool[1::2]  # neighbours in utility
    gap = np.abs(user.utility(left, 1) - user.utility(right, 1))
    assert np.median(gap) < 0.02  # nearly equal: the bias, not the taste, decides
    reps = 10
    L = np.concatenate([left, right] * reps)
    R = np.concatenate([right, left] * reps)
    ans = ask(user, L, R, run="bias")
    measured = 2 * (ans == "left").mean() - 1
    assert abs(measured - (1 - m) * b) < 2 * tolerance(0.5 * (1 + b), len(ans)), measured
    unbiased = ask(italic_user(mistake_rate=m), L, R, run="bias")
    assert abs(2 * (unbiased == "left").mean() - 1) < 2 * tolerance(0.5, len(ans))
    # and exactly: P = (1 + b) / 2 at equal utilities
    np.testing.assert_allclose(user.prob_left(pool[:5], pool[:5], 1), 0.5 * (1 + b))


def test_fatigue_raises_the_mistake_rate_and_the_neither_share_by_answer_index(pool):
    """A near-deterministic user on clear pairs: wrong answers are half the mistakes, so the
    mistake rate at answer n is twice the wrong share; Neither is fatigue's pass."""
    m0, fatigue, passes = 0.02, 0.2, 0.1
    user = italic_user(temperature=1e-3, mistake_rate=m0, fatigue=fatigue, fatigue_neither=passes)
    lo, hi = pool[:40], pool[-40:]  # clearly worse and clearly better than the target
    assert (user.utility(hi, 1).min() - user.utility(lo, 1).max()) > 0.05
    sessions, length = 40, 300
    numbers = np.tile(np.arange(1, length + 1), sessions)
    pick = np.random.default_rng(0).integers(0, 40, (len(numbers), 2))
    flip = np.random.default_rng(1).random(len(numbers)) < 0.5
    L = np.where(flip[:, None, None, None], hi[pick[:, 0]], lo[pick[:, 1]])
    R = np.where(flip[:, None, None, None], lo[pick[:, 1]], hi[pick[:, 0]])
    ans = np.concatenate([ask(user, L[s::sessions], R[s::sessions], run=f"s{s}", numbers=numbers[s::sessions])
                          for s in range(sessions)])
    numbers = np.concatenate([numbers[s::sessions] for s in range(sessions)])
    flip = np.concatenate([flip[s::sessions] for s in range(sessions)])
    right_answer = np.where(flip, "left", "right")
    for start in (1, 101, 201):
        sel = (numbers >= start) & (numbers < start + 100)
        n_ = numbers[sel]
        s_expected = float(np.mean(passes * (n_ - 1) / 100))
        s_measured = float((ans[sel] == "neither").mean())
        assert abs(s_measured - s_expected) < tolerance(s_expected, sel.sum()), (start, s_measured, s_expected)
        decided = sel & (ans != "neither")
        m_expected = float(np.mean(m0 + fatigue * (numbers[decided] - 1) / 100))
        m_measured = 2 * float((ans[decided] != right_answer[decided]).mean())
        assert abs(m_measured - m_expected) < 2 * tolerance(m_expected / 2, decided.sum()), (start, m_measured)
    np.testing.assert_allclose(user.mistake_rate_at([0, 1, 101, 1000]), [m0, m0, m0 + fatigue, 1.0])


def test_inconsistency_from_repeated_pairs(pool):
    """Each pair asked twice: the two answers differ at the configured rate, whatever P."""
    rng = np.random.default_rng(3)
    idx = rng.integers(0, len(pool), (3000, 2))
    idx = idx[idx[:, 0] != idx[:, 1]]
    L, R = pool[idx[:, 0]], pool[idx[:, 1]]
    for c in (0.0, 0.1, 0.3):
        user = italic_user(inconsistency=c, mistake_rate=0.05)
        first, second = ask(user, L, R, run="first"), ask(user, L, R, run="second")
        rate = float((first != second).mean())
        assert abs(rate - c) < tolerance(c, len(first)), (c, rate)
    # shown the other way round, a consistent user gives the mirrored answer
    consistent = italic_user(inconsistency=0.0)
    mirrored = ask(consistent, R, L, run="third")
    assert (mirrored == np.where(ask(consistent, L, R, run="first") == "left", "right", "left")).all()
    # off: every ask drawn afresh, so repeats disagree at the Bradley-Terry rate 2 q (1 - q)
    fresh = italic_user(mistake_rate=0.05)
    q = fresh.answer_probabilities(L, R, 1)[:, 0]
    rate = float((ask(fresh, L, R, run="first") != ask(fresh, L, R, run="second")).mean())
    expected = float(np.mean(2 * q * (1 - q)))
    assert abs(rate - expected) < tolerance(expected, len(L))


def test_skips_are_neither_in_their_band_and_separate_from_both(pool):
    user = italic_user(both_threshold=0.05, skip_threshold=0.3)
    rng = np.random.default_rng(4)
    idx = rng.integers(0, len(pool), (2000, 2))
    L, R = pool[idx[:, 0]], pool[idx[:, 1]]
    gap = np.abs(user.utility(L, 1) - user.utility(R, 1))
    ans = ask(user, L, R, run="skip")
    assert ((ans == "both") == (gap <= 0.05)).all()
    assert ((ans == "neither") == ((gap > 0.05) & (gap <= 0.3))).all()
    band = (gap > 0.05) & (gap <= 0.3)
    assert band.mean() > 0.1 and (gap > 0.3).mean() > 0.1


def test_drift_moves_the_targets_with_the_answer_number(pool):
    user = italic_user(axes=(Axis("slant", target=20.0, scale=10.0, units="raw", weight=1.0, drift=-10.0),))
    for n in (0, 1, 51, 301):
        moved = italic_user(axes=(Axis("slant", target=20.0 - 10.0 * max(n - 1, 0) / 100, scale=10.0,
                                       units="raw", weight=1.0),))
        np.testing.assert_array_equal(user.utility(pool, 1, number=n), moved.utility(pool, 1))
        np.testing.assert_array_equal(user.answer_probabilities(pool[:50], pool[50:100], 1, number=n),
                                      moved.answer_probabilities(pool[:50], pool[50:100], 1))
    # the answers follow: early in a session the more italic image wins, late the upright one
    upright, italic = pool[np.argsort(np.abs(user.utility(pool, 1, 401)))][:1], pool[-1:]
    early = ask(dataclasses.replace(user, temperature=1e-3, mistake_rate=0.0), italic, upright, numbers=[1])
    late = ask(dataclasses.replace(user, temperature=1e-3, mistake_rate=0.0), italic, upright, numbers=[401])
    assert early[0] == "left" and late[0] == "right"


def test_answers_with_behaviours_are_a_function_of_the_query_alone(pool):
    user = italic_user(position_bias=-0.2, fatigue=0.1, fatigue_neither=0.05, inconsistency=0.2, skip_threshold=0.02,
                       axes=(Axis("slant", target=20.0, scale=10.0, units="raw", weight=1.0, drift=3.0),))
    L, R = pool[:100], pool[100:200]
    qs = [Query(L[i], R[i], "Tess", 1, iteration=i, run="d", index=0, number=i + 1) for i in range(100)]
    batch = user.answer_batch(qs)
    assert batch == [user.answer(q) for q in reversed(qs)][::-1]
    assert user.answer_batch(qs[40:60]) == batch[40:60]
    p = user.answer_probabilities(L, R, 1, number=np.arange(1, 101))
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert (p >= 0).all() and (p[1:, 3] > 0).all()  # answer 1 is never tired
    # the exact probabilities match the sampled answers (100 asks of each of 100 pairs, by 100
    # users alike but for their seed: a user's held opinion of a pair is one draw of its seed)
    counts = np.zeros((100, 4))
    for rep in range(100):
        qs_rep = [dataclasses.replace(q, run=f"rep{rep}") for q in qs]
        for i, a in enumerate(dataclasses.replace(user, seed=rep).answer_batch(qs_rep)):
            counts[i, ANSWERS.index(a)] += 1
    freq = counts.sum(0) / counts.sum()
    expected = p.mean(0)
    assert np.all(np.abs(freq - expected) < [tolerance(e, 10000) for e in expected]), (freq, expected)


@pytest.mark.parametrize("field, value, message", [
    ("position_bias", 1.0, "position_bias must be a finite number in [-0.999, 0.999]"),
    ("fatigue", -0.1, "fatigue must be a finite number in [0, 1]"),
    ("fatigue_neither", 2.0, "fatigue_neither must be a finite number in [0, 1]"),
    ("inconsistency", 0.6, "inconsistency must be a finite number in [0, 0.5]"),
    ("skip_threshold", float("nan"), "skip_threshold must be a finite number"),
    ("inconsistency", "often", "inconsistency expected a number"),
])
def test_a_behaviour_out_of_range_is_refused_naming_it(field, value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        italic_user(**{field: value})
    data = {"users": [{"name": "Zoe", "description": "z", "axes": {"slant": {"target": 0.0}}, field: value}]}
    with pytest.raises(PanelError, match=rf"users\[0\] \('Zoe'\)\.{field}: "):
        parse_panel(data, "p.toml")


def test_behaviours_in_a_panel_file_load_back_equal(tmp_path):
    data = {"defaults": {"fatigue": 0.1},
            "users": [{"name": "Zoe", "description": "z", "position_bias": -0.3, "inconsistency": 0.15,
                       "skip_threshold": 0.2, "fatigue_neither": 0.05,
                       "axes": {"slant": {"target": 0.0, "drift": 2.5}, "thickness": {"target": 1.0}}},
                      {"name": "Yan", "description": "y", "axes": {"aspect": {"target": 1.0}}}]}
    users = parse_panel(data)
    assert users[0].fatigue == users[1].fatigue == 0.1 and users[0].axes[0].drift == 2.5
    assert users[1].inconsistency is None and users[1].position_bias == 0.0
    for suffix in (".toml", ".json"):
        path = save_panel(users, tmp_path / f"p{suffix}")
        assert load_panel(path) == users
    with pytest.raises(PanelError, match=r"axes\.slant\.drift: must be a finite number"):
        parse_panel({"users": [{"name": "Zoe", "description": "z", "axes": {"slant": {"target": 0, "drift": 1e9}}}]})
    # behaviours that are off are not written: the default panel dumps as before
    text = (save_panel(load_panel(), tmp_path / "d.toml")).read_text()
    assert "fatigue" not in text and "drift" not in text and "inconsistency" not in text

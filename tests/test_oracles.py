"""Oracle users: utility, legibility gate, answer model, disagreement, win rate, survey."""
import math
import subprocess
import sys

import numpy as np
import pytest

from hitl.feedback import Answer, FeedbackSource, Query, answer_all
from oracles import Axis, Gate, OracleUser, load_panel, survey, survey_details
from oracles import legibility, style
from oracles.images import as_images
from sim.seeding import stream_seed
from oracles.satisfaction import verdict
from oracles.users import TERM_MAX, perceive
from sim.datasets import stratified_split


@pytest.fixture(scope="module")
def panel():
    return load_panel()


@pytest.fixture(scope="module")
def test_digits(mnist):
    return stratified_split(mnist, 0.2, seed=0)[1]


def italic_user(**kw) -> OracleUser:
    """One raw axis, no gate: utility = -(sqrt(1 + ((slant - 20) / 10)^2) - 1) exactly."""
    args = dict(name="Tess", description="test: italic", gate=None, seed=7,
                axes=(Axis("slant", target=20.0, scale=10.0, units="raw", weight=1.0),))
    args.update(kw)
    return OracleUser(**args)


def queries(left, right, numeral, run="r", iteration=0, start=0, user="Tess"):
    return [Query(left[i], right[i], user, numeral, iteration, run, start + i) for i in range(len(left))]


def test_oracle_user_is_a_feedback_source(panel):
    u = panel[0]
    assert isinstance(u, FeedbackSource)
    assert u.kind == "oracle" and u.name == "Ada" and "\n" not in u.description


def test_utility_is_the_documented_formula(test_digits):
    u = italic_user()
    imgs = test_digits.of(3)[:50]
    d = np.clip((style.slant(imgs) - 20.0) / 10.0, -4, 4)
    np.testing.assert_allclose(u.utility(imgs, 3), -(np.sqrt(1 + d * d) - 1), rtol=0, atol=1e-12)


def test_gated_utility_adds_the_legibility_penalty_exactly(panel, test_digits):
    u = panel[2]  # Cleo: thickness and contrast in z units
    imgs = test_digits.of(5)[:40]
    measures, p, atyp = perceive(as_images(imgs), np.full(40, 5))
    style_u = sum(a.term(measures[a.measure], np.full(40, 5)) for a in u.axes)
    g = u.gate
    legible = (p >= g.illegible) & (atyp <= g.atypical)
    expected = (style_u - g.weight * np.maximum(0, math.log(g.confident) - np.log(p))
                - g.typical_weight * np.maximum(0, atyp))
    got = u.utility(imgs, 5)
    np.testing.assert_allclose(got[legible], expected[legible], atol=1e-12)
    assert legible.sum() >= 35


def test_prob_left_is_bradley_terry_of_the_utilities(test_digits):
    u = italic_user(temperature=0.7)
    a, b = test_digits.of(7)[:30], test_digits.of(7)[30:60]
    ua, ub = u.utility(a, 7), u.utility(b, 7)
    expected = np.exp(ua / 0.7) / (np.exp(ua / 0.7) + np.exp(ub / 0.7))
    np.testing.assert_allclose(u.prob_left(a, b, 7), expected, atol=1e-12)
    np.testing.assert_allclose(u.prob_left(a, b, 7) + u.prob_left(b, a, 7), 1.0, atol=1e-12)


def test_choice_frequencies_match_bradley_terry_probabilities(test_digits):
    """Sampled answers match (1 - eps) P + eps / 2 within binomial error (chi-square test)."""
    from scipy.stats import chi2

    eps = 0.1
    u = italic_user(mistake_rate=eps, both_threshold=0.0, temperature=0.5)
    a, b = test_digits.of(4)[:20], test_digits.of(4)[20:40]
    q = (1 - eps) * u.prob_left(a, b, 4) + eps / 2
    reps = 400
    left = np.repeat(a, reps, 0)
    right = np.repeat(b, reps, 0)
    answers = u.answer_batch(queries(left, right, 4, run="freq"))
    assert set(answers) <= {Answer.LEFT, Answer.RIGHT}
    k = np.array([a_ is Answer.LEFT for a_ in answers]).reshape(20, reps).sum(1)
    z = (k - reps * q) / np.sqrt(reps * q * (1 - q))
    assert np.abs(z).max() < 4.0, z
    assert chi2.sf((z ** 2).sum(), df=20) > 1e-3
    assert np.ptp(q) > 0.3  # the pairs span a real range of probabilities


def test_both_when_within_threshold_and_probabilities_sum_to_one(panel, test_digits):
    u = panel[0]
    imgs = test_digits.of(2)[:10]
    assert u.answer_batch(queries(imgs, imgs, 2, user=u.name)) == [Answer.BOTH] * 10
    p = u.answer_probabilities(test_digits.of(2)[:50], test_digits.of(2)[50:100], 2)
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert (p >= 0).all()


def test_answers_depend_only_on_seed_run_numeral_iteration_index(test_digits):
    u = italic_user()
    a, b = test_digits.of(1)[:30], test_digits.of(1)[30:60]
    qs = queries(a, b, 1, run="study-1", iteration=12)
    batch = u.answer_batch(qs)
    one_by_one = [u.answer(q) for q in reversed(qs)][::-1]
    assert batch == one_by_one
    assert u.answer_batch(qs[10:20]) == batch[10:20]  # a resumed study asks a suffix again
    q0 = qs[3]
    assert u.draw(q0) == np.random.default_rng(stream_seed(7, "study-1", 1, 12, 3)).random()
    other = italic_user(seed=8)
    draws = np.array([[u.draw(q), other.draw(q)] for q in qs])
    assert (draws[:, 0] != draws[:, 1]).all()
    with pytest.raises(ValueError, match="iteration must be a non-negative integer"):
        u.draw(Query(a[0], b[0], "Tess", 1, iteration=-1))


def test_draws_are_identical_in_another_process():
    """No salted hash(): a fresh interpreter with another PYTHONHASHSEED draws the same."""
    code = ("import numpy as np; from hitl.feedback import Query; from oracles.users import OracleUser, Axis;"
            "u = OracleUser('Tess', 'x', (Axis('slant', 0.0),), None, seed=7);"
            "z = np.zeros((28, 28), np.float32);"
            "print(repr([u.draw(Query(z, z, 'Tess', n, i, 'run-' + str(i), i % 10))"
            " for n in range(10) for i in range(5)]))")
    u = OracleUser("Tess", "x", (Axis("slant", 0.0),), None, seed=7)
    z = np.zeros((28, 28), np.float32)
    here = [u.draw(Query(z, z, "Tess", n, i, "run-" + str(i), i % 10)) for n in range(10) for i in range(5)]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONHASHSEED": "12345", "PATH": "/usr/bin:/bin"})
    assert eval(out.stdout) == here


def _legible_and_illegible(user, digits, numeral):
    """Real digits of the numeral the user reads, and real digits of other numerals it cannot."""
    own = digits.of(numeral)
    other = digits.images[digits.labels != numeral][::7]
    leg = own[user.legible(own, numeral)][:30]
    ill = other[~user.legible(other, numeral)][:30]
    assert len(leg) == 30 and len(ill) == 30
    return leg, ill


def test_an_illegible_image_never_wins_against_a_legible_one(panel, test_digits):
    rng = np.random.default_rng(3)
    for numeral in (0, 4, 8):
        for u in panel:
            leg, ill = _legible_and_illegible(u, test_digits, numeral)
            # utilities: every illegible image ranks below every legible one
            assert u.utility(ill, numeral).max() < u.utility(leg, numeral).min()
            # answers, in both positions, over many draws
            i, j = rng.integers(0, 30, 300), rng.integers(0, 30, 300)
            first = u.answer_batch(queries(ill[i], leg[j], numeral, run="gate", user=u.name))
            second = u.answer_batch(queries(leg[j], ill[i], numeral, run="gate", start=300, user=u.name))
            assert set(first) == {Answer.RIGHT} and set(second) == {Answer.LEFT}
            both = u.answer_batch(queries(ill[i], ill[j], numeral, run="gate", user=u.name))
            assert set(both) == {Answer.NEITHER}
            assert u.win_rate(ill, leg, numeral) == 0.0


def test_the_gate_is_graded_below_and_above_the_threshold(test_digits):
    u = OracleUser("Gia", "test: legibility only", (Axis("slant", 0.0, weight=0.0),), Gate(), seed=1)
    imgs = np.concatenate([test_digits.of(6), test_digits.images[test_digits.labels != 6][:300]])
    p, atyp = legibility.read(imgs, 6)
    util = u.utility(imgs, 6)
    typical = atyp <= 0
    # among typical images, utility falls with log p wherever p is below `confident`
    order = np.argsort(p[typical])
    assert np.all(np.diff(util[typical][order]) >= -1e-12)
    assert util.max() == 0.0 and util.min() < u.utility_floor
    assert u.utility_floor == pytest.approx(-(3.0 * math.log(0.95 / 0.5) + 1.0 * 1.0) - 1.0)
    assert TERM_MAX == pytest.approx(math.sqrt(17) - 1)


def test_the_ten_default_users_disagree_on_mnist_pairs(panel, mnist):
    """1,000 fixed pairs of real digits (100 per numeral): every two users disagree on at least
    20% of the pairs on which both give a decisive (Left/Right) considered judgement."""
    rng = np.random.default_rng(2024)
    nums = np.repeat(np.arange(10), 100)
    idx = np.array([rng.choice(np.flatnonzero(mnist.labels == n), 2, replace=False) for n in nums])
    left, right = mnist.images[idx[:, 0]], mnist.images[idx[:, 1]]
    decisions = []
    for u in panel:
        ul, ll = u.judge(left, nums)
        ur, lr = u.judge(right, nums)
        win, lose = u.considered(ul, ur, ll, lr)
        decisions.append(np.where(win, 1, np.where(lose, -1, 0)))
        assert (win | lose).mean() > 0.9  # mostly decisive
    d = np.array(decisions)
    worst = 1.0
    for i in range(len(panel)):
        for j in range(i + 1, len(panel)):
            both = (d[i] != 0) & (d[j] != 0)
            worst = min(worst, (d[i][both] != d[j][both]).mean())
    assert worst >= 0.20, worst


def test_win_rate_is_antisymmetric_and_half_against_itself(panel, test_digits):
    u = panel[1]  # Ben: italic
    a, b = test_digits.of(9)[:25], test_digits.of(9)[25:50]
    assert u.win_rate(a, a, 9) == 0.5
    ab, ba = u.win_rate(a, b, 9), u.win_rate(b, a, 9)
    assert ab + ba == pytest.approx(1.0)
    assert u.win_rate(a, b, 9, pairing="paired") == pytest.approx(1 - u.win_rate(b, a, 9, pairing="paired"))
    noisy = u.win_rate(a, b, 9, judgement="answers")  # expected share of Left among Left/Right
    probs = u.answer_probabilities(np.repeat(a, 25, 0), np.tile(b, (25, 1, 1, 1)), 9)
    assert noisy == pytest.approx(probs[:, 0].sum() / probs[:, :2].sum())
    with pytest.raises(ValueError, match="equal sizes"):
        u.win_rate(a, b[:3], 9, pairing="paired")


def sheared(images, s):
    import cv2

    from sim.camera import Camera

    out = []
    for img in images:
        big = cv2.resize(img[0], (112, 112), interpolation=cv2.INTER_LINEAR)
        m = np.array([[1.0, -s, s * 56.0], [0.0, 1.0, 0.0]], np.float32)
        out.append(Camera()(1.0 - cv2.warpAffine(big, m, (112, 112))[None])[0][0])
    return np.stack(out)


def upright(digits, numeral, n=20):
    imgs = digits.of(numeral)
    return imgs[np.abs(style.slant(imgs)) < 5][:n]


@pytest.mark.parametrize("numeral", [1, 7])
def test_users_prefer_writing_near_their_targets(panel, test_digits, numeral):
    """The taste, not the legibility gate: of two versions of the same digit that both read as
    the numeral, the one nearer the user's target wins (the gate is a trained classifier whose
    calls on a sheared glyph move with the CPU's arithmetic, so pairs it decides are left out);
    over every pair of the sets, the nearer set wins clearly."""
    users = {u.name: u for u in panel}
    base = upright(test_digits, numeral)
    right, left = sheared(base, 0.45), sheared(base, -0.2)  # Eve's slant target is -15 degrees
    for name, nearer, farther in (("Ben", right, base),  # italic: right lean
                                  ("Eve", left, base),  # backhand: left lean
                                  ("Ada", base, right)):  # formal: upright
        u = users[name]
        (ua, la), (ub, lb) = u.judge(nearer, numeral), u.judge(farther, numeral)
        both = la & lb
        assert both.sum() >= 12, (name, both.sum())
        assert (ua[both] > ub[both]).mean() >= 0.9, name
        assert u.win_rate(nearer, farther, numeral, "all") > 0.7, name


def test_survey_rule_and_ratings(panel, test_digits):
    assert verdict(8, 10, 10, 10, 0.7, 0.5, 0.5).rating == "Good"
    assert verdict(6, 10, 10, 10, 0.7, 0.5, 0.5).rating == "Fair"
    assert verdict(4, 10, 10, 10, 0.7, 0.5, 0.5).rating == "Poor"
    assert verdict(9, 10, 4, 10, 0.7, 0.5, 0.5).rating == "Poor"  # mostly illegible
    # the taste's branch with a user without a gate (whose calls on sheared glyphs would move with
    # the CPU's arithmetic): italic writing is Good to an italic taste, upright writing Poor
    tess = italic_user()
    base = upright(test_digits, 7)
    italic = sheared(base, 0.45)
    assert survey(tess, italic, base, 7) == "Good"
    assert survey(tess, base, italic, 7) == "Poor"
    r = survey_details(tess, italic, base, 7)
    assert r.win_rate >= 0.9 and r.legible == 1.0 and r.decisive > 0
    # the gate's branch: writing that is not the numeral at all is Poor to a gated user
    ben = {u.name: u for u in panel}["Ben"]
    scribbles = test_digits.images[test_digits.labels != 7][:20]
    assert survey(ben, scribbles, base, 7) == "Poor"


def test_utility_rejects_bad_input(panel):
    with pytest.raises(ValueError, match="images must be"):
        panel[0].utility(np.zeros((3, 28)), 1)
    with pytest.raises(ValueError, match="numerals must lie in 0..9"):
        panel[0].utility(np.zeros((1, 28, 28)), 11)
    with pytest.raises(ValueError, match="axis measure 'beauty' is not one of"):
        Axis("beauty", 1.0)
    with pytest.raises(ValueError, match="mistake_rate"):
        italic_user(mistake_rate=1.5)


def test_answer_all_uses_the_batch_path(panel, test_digits):
    u = panel[3]
    a, b = test_digits.of(0)[:12], test_digits.of(0)[12:24]
    qs = queries(a, b, 0, user=u.name)
    assert answer_all(u, qs) == [u.answer(q) for q in qs]

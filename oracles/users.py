"""An oracle user: a synthetic participant who chooses between two written numerals by taste.

It stands in for one of the ten people of paper 000 and answers the learner's pair
comparisons through :class:`hitl.feedback.FeedbackSource`.  It sees images only.

**Utility.**  Each user weighs a few style *axes* (``oracles.style`` measurements): an axis has
a preferred ``target``, a ``scale`` and a ``weight``.  In ``"z"`` units (the default) the
measurement is first standardised per numeral against ordinary handwriting (median and spread
on the MNIST training digits, :func:`oracles.style.reference_stats`), so ``target = 2`` means
"two spreads above the typical writer's value for this numeral"; ``"raw"`` units use the
measurement itself (degrees for ``slant``).  With ``d = (value - target) / scale`` clipped to
``[-4, 4]`` the axis contributes the pseudo-Huber term ``-weight * (sqrt(1 + d^2) - 1)``:
quadratic near the target, linear farther away (a smooth slope the learner can climb),
bounded below by ``-weight * (sqrt(17) - 1)``.

**Legibility gate.**  The legibility judge (:mod:`oracles.legibility`) gives ``p``, the
classifier's probability that the image shows the asked numeral, and ``a``, the image's
atypicality (spreads beyond the 99th percentile of real digits of the numeral in the
classifier's feature space).  An image is *illegible* when ``p < gate.illegible`` or
``a > gate.atypical``.  A legible image loses
``gate.weight * max(0, log(gate.confident) - log p) + gate.typical_weight * max(0, a)``:
nothing when it reads confidently as an ordinary form of the numeral, more the less it does
(a slope the learner can climb).  An illegible image is judged on legibility alone: from a
floor below the lowest utility any legible image can have, it loses
``gate.weight * max(0, log(gate.illegible) - log p) + gate.typical_weight * max(0, a - gate.atypical)``,
so it ranks below every legible image of the numeral and still shows the way back.

**Answer model** for a pair (left, right) asked as the user's ``n``-th answer of a session
(``query.number``, 1-based; 0, not counted, reads as 1), in this order:

0. fatigue's pass: with probability ``s_n = min(1, fatigue_neither * (n - 1) / 100)``: ``Neither``
   whatever the pair (a tired user passes);
1. both illegible (gated user): ``Neither``;
2. exactly one illegible: the legible one, always (no mistakes: an illegible image never wins);
3. ``|u_left - u_right| <= both_threshold``: ``Both``;
4. ``|u_left - u_right| <= skip_threshold``: ``Neither`` (a skip: the user cannot decide and
   passes; separate from Both, which the learner trains on as mu = 0.5, where a skip is dropped);
5. otherwise ``Left`` with probability ``q = (1 - m_n) * P + m_n / 2`` and ``Right`` otherwise, where
   ``P = 1/2 (1 + tanh((u_l - u_r) / (2 T) + atanh(b)))`` is the Bradley-Terry probability of
   paper 000 eq. 1 with temperature ``T`` (:meth:`prob_left`) shifted by the position bias ``b``
   (``P = (1 + b) / 2`` on a pair of equal utility: ``b > 0`` prefers the left image when unsure,
   ``b < 0`` the right; a logit offset of ``2 atanh(b)``), and a mistake is a uniformly random
   click, as in the human model of Christiano et al. (paper 000's ref. [26]), at the fatigued
   rate ``m_n = min(1, mistake_rate + fatigue * (n - 1) / 100)``.

Drift: each axis's target moves by ``axis.drift`` (its own units) per 100 answers, so at answer
``n`` the utility is taken with ``target + drift * (n - 1) / 100`` (a taste that changes over the
study).  :meth:`utility`, :meth:`judge` and the win rates judge with the taste at answer
``number`` (default 0: the taste the user starts with).

The random draw of each answer is a function of (user seed, ``query.run``,
``query.numeral``, ``query.iteration``, ``query.index``) only: ``np.random.default_rng`` seeded
with ``sim.seeding.stream_seed(seed, run, numeral, iteration, index)``; its first uniform decides
rule 5, its second fatigue's pass, its third inconsistency's flip.  A replayed or resumed study,
in any process and in any order, gets identical answers.

**Inconsistency.**  With ``inconsistency = None`` (the default) every ask draws afresh, so a pair
asked twice disagrees at the Bradley-Terry rate ``2 q (1 - q)``.  With a number ``c`` in
``[0, 0.5]`` the user holds an opinion of each pair: rule 5 draws its uniform from the pair
itself (``stream_seed(seed, "pair", digest of the two images in a fixed order)``, the same for
the pair shown either way round), and each ask then flips Left and Right with probability
``f = (1 - sqrt(1 - 2 c)) / 2``; two asks of one pair (same ``n``) flip differently with
probability ``2 f (1 - f) = c``, so the same pair asked twice is answered differently at rate
``c`` exactly, whatever ``q`` (0: a perfectly consistent user).

With every behaviour off (``position_bias = fatigue = fatigue_neither = skip_threshold = 0``,
``inconsistency = None``, no axis drift: the defaults) the answers are bit for bit those of the
model without them.

**Ranges** (:data:`LIMITS`, checked on every user, from a panel file or from Python): each
number is finite and lies in its range, within which every utility is finite (above
:attr:`OracleUser.utility_floor` minus the gate's slopes) and the Bradley-Terry probability is
well defined.  A user's name is a safe name (``hitl.feedback.check_user_name``); its description
one line of printable text.
"""
from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import ClassVar, Sequence

import numpy as np

from hitl.feedback import Answer, Query, check_user_name
from oracles import style
from oracles import legibility
from oracles.images import as_images, as_numerals
from sim.seeding import stream_seed

CLIP = 4.0  # an axis stops getting worse this many scales away from its target
TERM_MAX = math.sqrt(1.0 + CLIP * CLIP) - 1.0  # the most one unit of axis weight can cost
FLOOR_MARGIN = 1.0  # illegible images sit at least this far below every legible one
UNITS = ("z", "raw")
ANSWERS = (Answer.LEFT, Answer.RIGHT, Answer.BOTH, Answer.NEITHER)  # columns of answer_probabilities
# the sane range of every parameter (see module doc), [lo, hi]
LIMITS = {
    "target": (-1e3, 1e3),  # z units: spreads of ordinary handwriting; raw: the measurement's own (degrees)
    "weight": (0.0, 1e3),
    "scale": (1e-3, 1e3),
    "temperature": (1e-3, 1e3),
    "mistake_rate": (0.0, 1.0),
    "both_threshold": (0.0, 1e3),
    "skip_threshold": (0.0, 1e3),
    "position_bias": (-0.999, 0.999),  # P(Left) - P(Right) on a pair of equal utility, before mistakes
    "fatigue": (0.0, 1.0),  # mistake rate added per 100 answers of a session
    "fatigue_neither": (0.0, 1.0),  # share of Neither added per 100 answers of a session
    "inconsistency": (0.0, 0.5),  # rate at which a pair asked twice is answered differently
    "drift": (-1e3, 1e3),  # an axis target's move per 100 answers, in the target's units
    "gate.weight": (0.0, 1e3),
    "gate.typical_weight": (0.0, 1e3),
    "gate.atypical": (0.0, 1e3),
    "gate.confident": (1e-6, 1.0),
    "gate.illegible": (1e-6, 1.0),
}
SEED_MAX = 2**63 - 1
# the answer model's numbers of a user (panel fields; inconsistency may also be None: off)
BEHAVIOUR_FIELDS = ("temperature", "mistake_rate", "both_threshold", "skip_threshold", "position_bias", "fatigue",
                    "fatigue_neither", "inconsistency")
OFF = {"skip_threshold": 0.0, "position_bias": 0.0, "fatigue": 0.0, "fatigue_neither": 0.0, "inconsistency": None}
DESCRIPTION_MAX = 200  # characters


def out_of_range(key: str, value) -> str | None:
    """Why ``value`` is not a valid ``key`` of :data:`LIMITS` (None: it is)."""
    lo, hi = LIMITS[key]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return f"expected a number, got {value!r}"
    try:
        ok = lo <= float(value) <= hi  # NaN fails; an int too large for a float raises
    except OverflowError:
        ok = False
    return None if ok else f"must be a finite number in [{lo:g}, {hi:g}], got {value!r}"


def check_description(text) -> str | None:
    """Why ``text`` is not a user's description (None: it is): one line of printable text."""
    if not isinstance(text, str) or not text.strip() or len(text) > DESCRIPTION_MAX or not text.isprintable():
        return f"required, one line of printable text of at most {DESCRIPTION_MAX} characters; got {text!r}"
    return None


@dataclass(frozen=True)
class Axis:
    """One strongly or weakly held taste: ``measure`` close to ``target`` (see module doc)."""

    measure: str
    target: float
    weight: float = 1.0
    scale: float = 1.0
    units: str = "z"
    drift: float = 0.0  # the target's move per 100 answers of a session (see module doc)

    def __post_init__(self):
        if self.measure not in style.MEASUREMENTS:
            raise ValueError(f"axis measure {self.measure!r} is not one of {', '.join(style.NAMES)}")
        if self.units not in UNITS:
            raise ValueError(f"axis {self.measure}: units must be 'z' or 'raw'; got {self.units!r}")
        for name in ("target", "weight", "scale", "drift"):
            why = out_of_range(name, getattr(self, name))
            if why:
                raise ValueError(f"axis {self.measure}: {name} {why}")

    def target_at(self, numbers) -> np.ndarray | float:
        """The target at answer ``numbers`` of a session (drift; 0 or 1: the starting target)."""
        if self.drift == 0.0:
            return self.target
        return self.target + self.drift * np.maximum(np.asarray(numbers, np.float64) - 1.0, 0.0) / 100.0

    def distance(self, values: np.ndarray, numerals: np.ndarray, numbers=0) -> np.ndarray:
        """Signed distance from the target (at answer ``numbers``) in scales, clipped to
        [-CLIP, CLIP] (NaN -> CLIP)."""
        v = np.asarray(values, np.float64)
        if self.units == "z":
            v = style.reference_stats().standardise(self.measure, v, numerals)
        d = (v - self.target_at(numbers)) / self.scale
        return np.clip(np.nan_to_num(d, nan=CLIP), -CLIP, CLIP)

    def term(self, values: np.ndarray, numerals: np.ndarray, numbers=0) -> np.ndarray:
        """This axis's share of the utility, in ``[-weight * TERM_MAX, 0]``."""
        d = self.distance(values, numerals, numbers)
        return -self.weight * (np.sqrt(1.0 + d * d) - 1.0)


@dataclass(frozen=True)
class Gate:
    """The legibility gate (see module doc).  Probabilities are of the asked numeral."""

    weight: float = 3.0  # utility lost per unit of log-probability below `confident`
    confident: float = 0.95  # reading at least this surely costs nothing
    illegible: float = 0.5  # below this probability the image does not read as the numeral
    typical_weight: float = 1.0  # utility lost per spread of atypicality beyond real digits'
    atypical: float = 1.0  # above this atypicality the image reads as no real digit

    def __post_init__(self):
        for name in ("weight", "confident", "illegible", "typical_weight", "atypical"):
            why = out_of_range(f"gate.{name}", getattr(self, name))
            if why:
                raise ValueError(f"gate {name} {why}")
        if not 0.0 < self.illegible <= self.confident <= 1.0:
            raise ValueError(f"gate needs 0 < illegible <= confident <= 1; got illegible="
                             f"{self.illegible}, confident={self.confident}")


class _PerceptionCache:
    """Measurements and legibility of recent batches, keyed by the images' content: ten users
    judging the same images (a survey, a panel-wide comparison) measure them once."""

    def __init__(self, size: int = 16):
        self.size = size
        self._store: OrderedDict[bytes, tuple[dict, np.ndarray, np.ndarray]] = OrderedDict()

    def __call__(self, x: np.ndarray, nums: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray]:
        """(measurements, p of the numeral, atypicality) of images ``[B, 28, 28]``."""
        key = hashlib.blake2b(x.tobytes() + nums.tobytes(), digest_size=16).digest()
        hit = self._store.get(key)
        if hit is not None:
            self._store.move_to_end(key)
            return hit
        # identical images in one batch (a pair set drawn from a few images) are judged once
        rows = np.concatenate([x.reshape(len(x), -1).view(np.uint8),
                               nums.astype(np.int64).reshape(-1, 1).view(np.uint8)], axis=1)
        rows = np.ascontiguousarray(rows).view(np.dtype((np.void, rows.shape[1]))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        xu, nu = x[first], nums[first]
        m, p, atyp = style.measure(xu, nu), *legibility.read(xu, nu)
        result = ({k: v[inverse] for k, v in m.items()}, p[inverse], atyp[inverse])
        self._store[key] = result
        while len(self._store) > self.size:
            self._store.popitem(last=False)
        return result


perceive = _PerceptionCache()


def _nonneg_int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"query {what} must be a non-negative integer to seed the answer; got {value!r}")
    return int(value)


@dataclass(frozen=True)
class OracleUser:
    """A synthetic participant (``hitl.feedback.FeedbackSource`` of kind ``"oracle"``)."""

    name: str
    description: str
    axes: tuple[Axis, ...]
    gate: Gate | None = field(default_factory=Gate)
    temperature: float = 1.0
    mistake_rate: float = 0.05
    both_threshold: float = 0.1
    seed: int = 0
    # human-like behaviours, all off by default (see module doc)
    position_bias: float = 0.0
    fatigue: float = 0.0
    fatigue_neither: float = 0.0
    inconsistency: float | None = None
    skip_threshold: float = 0.0
    # a taste from outside the package, by import path (MODULE:FUNCTION or FILE.py:FUNCTION):
    # ``taste(images [B, 28, 28] in [0, 1], numerals [B]) -> [B]`` higher for writing the user
    # prefers, added to the axes' terms at ``taste_weight`` (clipped to what one axis can weigh)
    taste: str = ""
    taste_weight: float = 1.0

    kind: ClassVar[str] = "oracle"

    def __post_init__(self):
        check_user_name(self.name)
        why = check_description(self.description)
        if why:
            raise ValueError(f"user {self.name}: description: {why}")
        object.__setattr__(self, "axes", tuple(self.axes))
        if not all(isinstance(a, Axis) for a in self.axes):
            raise ValueError(f"user {self.name}: axes must be Axis objects")
        seen = [a.measure for a in self.axes]
        if len(set(seen)) != len(seen):
            raise ValueError(f"user {self.name}: an axis appears twice in {seen}")
        if self.gate is not None and not isinstance(self.gate, Gate):
            raise ValueError(f"user {self.name}: gate must be a Gate or None")
        for name in BEHAVIOUR_FIELDS:
            if name == "inconsistency" and self.inconsistency is None:
                continue
            why = out_of_range(name, getattr(self, name))
            if why:
                raise ValueError(f"user {self.name}: {name} {why}")
        seed_ok = not isinstance(self.seed, bool) and isinstance(self.seed, (int, np.integer))
        if not (seed_ok and 0 <= self.seed <= SEED_MAX):
            raise ValueError(f"user {self.name}: seed must be an integer in [0, 2**63 - 1]; got {self.seed!r}")
        if not isinstance(self.taste, str):
            raise ValueError(f"user {self.name}: taste must be an import path, MODULE:FUNCTION; got {self.taste!r}")
        why = out_of_range("weight", self.taste_weight)
        if why:
            raise ValueError(f"user {self.name}: taste_weight {why}")
        if self.taste:
            self._taste_function()  # it imports and is callable, or the user is refused now

    def _taste_function(self):
        from sim.plugins import load_plugin

        return load_plugin(self.taste, f"user {self.name}'s taste")

    def _taste_term(self, x: np.ndarray, nums: np.ndarray) -> np.ndarray:
        """The taste's share of the utility, in ``[-taste_weight, taste_weight] * TERM_MAX``."""
        if not self.taste:
            return np.zeros(len(nums), np.float64)
        t = np.asarray(self._taste_function()(x[:, 0] if x.ndim == 4 else x, nums), np.float64)
        if t.shape != (len(nums),) or not np.isfinite(t).all():
            raise ValueError(f"user {self.name}'s taste {self.taste}: expected {len(nums)} finite numbers, "
                             f"one per image; got shape {t.shape}")
        return self.taste_weight * np.clip(t, -TERM_MAX, TERM_MAX)

    # ------------------------------------------------------------------ judgement of images
    @property
    def gated(self) -> bool:
        return self.gate is not None

    @property
    def utility_floor(self) -> float:
        """Utilities of illegible images lie below this; every legible image's lie above it."""
        style_min = -(sum(a.weight for a in self.axes) + (self.taste_weight if self.taste else 0.0)) * TERM_MAX
        g = self.gate
        gate_min = -(g.weight * math.log(g.confident / g.illegible) + g.typical_weight * g.atypical) if g else 0.0
        return style_min + gate_min - FLOOR_MARGIN

    def judge(self, images, numeral, number=0) -> tuple[np.ndarray, np.ndarray]:
        """(utility ``[B]``, legible ``[B]`` bool) of a batch: :meth:`utility` and :meth:`legible`
        in one pass, with the taste at answer ``number`` of a session (an int or one per image;
        it matters only for a drifting user)."""
        x = as_images(images)
        nums = as_numerals(numeral, len(x))
        measures, p, atyp = perceive(x, nums)
        return self._utility(measures, p, atyp, nums, number, self._taste_term(x, nums))

    @property
    def drifts(self) -> bool:
        return any(a.drift != 0.0 for a in self.axes)

    def _utility(self, measures: dict, p: np.ndarray, atyp: np.ndarray,
                 nums: np.ndarray, number=0, taste=None) -> tuple[np.ndarray, np.ndarray]:
        u = np.zeros(len(nums), np.float64) if taste is None else np.array(taste, np.float64)
        for a in self.axes:
            u += a.term(measures[a.measure], nums, number)
        if self.gate is None:
            return u, np.ones(len(nums), bool)
        g = self.gate
        logp = np.log(np.maximum(p, 1e-12))
        u = (u - g.weight * np.maximum(0.0, math.log(g.confident) - logp)
             - g.typical_weight * np.maximum(0.0, atyp))
        legible = (p >= g.illegible) & (atyp <= g.atypical)
        below = (self.utility_floor - g.weight * np.maximum(0.0, math.log(g.illegible) - logp)
                 - g.typical_weight * np.maximum(0.0, atyp - g.atypical))
        return np.where(legible, u, below), legible

    def utility(self, images, numeral, number=0) -> np.ndarray:
        """Deterministic utility of each image as the numeral, including the legibility gate
        (taste at answer ``number``: see :meth:`judge`)."""
        return self.judge(images, numeral, number)[0]

    def legible(self, images, numeral) -> np.ndarray:
        """Whether each image reads as the numeral (all True for an ungated user)."""
        return self.judge(images, numeral)[1]

    def prob_left(self, left_images, right_images, numeral) -> np.ndarray:
        """Bradley-Terry probability that left is preferred (paper 000 eq. 1 with temperature
        and the position bias), before mistakes and the Both / Neither thresholds."""
        ul, _ = self.judge(left_images, numeral)
        ur, _ = self.judge(right_images, numeral)
        if len(ul) != len(ur):
            raise ValueError(f"{len(ul)} left images but {len(ur)} right images")
        return _bt(ul - ur, self.temperature, self.position_bias)

    # ------------------------------------------------------------------ the answer model
    def mistake_rate_at(self, number) -> np.ndarray:
        """``m_n``: the mistake rate at answer ``number`` of a session (fatigue)."""
        n = np.maximum(np.asarray(number, np.float64) - 1.0, 0.0)
        if self.fatigue == 0.0:
            return np.full(n.shape, self.mistake_rate)
        return np.minimum(1.0, self.mistake_rate + self.fatigue * n / 100.0)

    def pass_rate_at(self, number) -> np.ndarray:
        """``s_n``: the probability of fatigue's pass (Neither) at answer ``number``."""
        n = np.maximum(np.asarray(number, np.float64) - 1.0, 0.0)
        return np.minimum(1.0, self.fatigue_neither * n / 100.0)

    @property
    def flip_rate(self) -> float:
        """``f``: an ask's chance to flip the held opinion, ``2 f (1 - f) = inconsistency``."""
        c = self.inconsistency or 0.0
        return 0.5 * (1.0 - math.sqrt(max(0.0, 1.0 - 2.0 * c)))

    def _rules(self, ul, ur, ll, lr, number=0) -> tuple[np.ndarray, np.ndarray]:
        """Rules 1-5 of the answer model: (``[B]`` fixed answer, index into ANSWERS or -1 where
        rule 5 draws; ``[B]`` q, the probability of Left under rule 5)."""
        delta = ul - ur
        m = self.mistake_rate_at(number)
        q = (1.0 - m) * _bt(delta, self.temperature, self.position_bias) + 0.5 * m
        fixed = np.full(len(ul), -1)
        if self.skip_threshold > 0.0:
            fixed[np.abs(delta) <= self.skip_threshold] = 3
        fixed[np.abs(delta) <= self.both_threshold] = 2
        if self.gated:
            fixed[ll & ~lr] = 0
            fixed[~ll & lr] = 1
            fixed[~ll & ~lr] = 3
        return fixed, np.broadcast_to(q, delta.shape)

    def _answer_probs(self, ul, ur, ll, lr, number=0) -> np.ndarray:
        """``[B, 4]`` probabilities of (Left, Right, Both, Neither), the answer model's rules."""
        fixed, q = self._rules(ul, ur, ll, lr, number)
        f = self.flip_rate
        if f:
            q = q * (1.0 - f) + (1.0 - q) * f
        out = np.zeros((len(ul), 4))
        out[:, 0], out[:, 1] = q, 1.0 - q
        for k in range(4):
            out[fixed == k] = np.eye(4)[k]
        if self.fatigue_neither:
            s = np.broadcast_to(self.pass_rate_at(number), (len(ul),))[:, None]
            out = out * (1.0 - s) + s * np.eye(4)[3]
        return out

    def answer_probabilities(self, left_images, right_images, numeral, number=0) -> np.ndarray:
        """Exact ``[B, 4]`` probabilities of the answers (columns: Left, Right, Both, Neither) at
        answer ``number`` of a session (an int or one per pair)."""
        ul, ll = self.judge(left_images, numeral, number)
        ur, lr = self.judge(right_images, numeral, number)
        if len(ul) != len(ur):
            raise ValueError(f"{len(ul)} left images but {len(ur)} right images")
        return self._answer_probs(ul, ur, ll, lr, number)

    def _key(self, query: Query) -> int:
        return stream_seed(int(self.seed), query.run, _nonneg_int(query.numeral, "numeral"),
                           _nonneg_int(query.iteration, "iteration"), _nonneg_int(query.index, "index"))

    def draw(self, query: Query) -> float:
        """The query's uniform draw in [0, 1): a function of (seed, run, numeral, iteration,
        index) only, stable across processes (``sim.seeding.stream_seed``)."""
        return float(np.random.default_rng(self._key(query)).random())

    def draws(self, query: Query) -> np.ndarray:
        """The query's three uniforms (rule 5, fatigue's pass, inconsistency's flip); the first
        is :meth:`draw`."""
        return np.random.default_rng(self._key(query)).random(3)

    def pair_draw(self, left, right) -> tuple[float, bool]:
        """(the uniform of the held opinion of a pair, whether ``left`` comes first in the pair's
        fixed order): a function of the user's seed and the two images alone."""
        dl = hashlib.blake2b(np.ascontiguousarray(left, np.float32).tobytes(), digest_size=16).hexdigest()
        dr = hashlib.blake2b(np.ascontiguousarray(right, np.float32).tobytes(), digest_size=16).hexdigest()
        first, second = sorted((dl, dr))
        return float(np.random.default_rng(stream_seed(int(self.seed), "pair", first, second)).random()), dl == first

    def answer_batch(self, queries: Sequence[Query]) -> list[Answer]:
        """Answer many queries at once (one measurement pass, one classifier pass)."""
        queries = list(queries)
        if not queries:
            return []
        left = np.stack([as_images(q.left)[0] for q in queries])
        right = np.stack([as_images(q.right)[0] for q in queries])
        nums = np.array([_nonneg_int(q.numeral, "numeral") for q in queries], np.int64)
        b = len(queries)
        number = 0
        if self.drifts or self.fatigue or self.fatigue_neither:
            number = np.array([_nonneg_int(q.number, "number") for q in queries], np.int64)
        u, legible = self.judge(np.concatenate([left, right]), np.concatenate([nums, nums]),
                                np.concatenate([number, number]) if np.ndim(number) else 0)
        fixed, q = self._rules(u[:b], u[b:], legible[:b], legible[b:], number)
        if self.inconsistency is None and not self.fatigue_neither:
            draws = np.array([self.draw(q_) for q_ in queries])
            pick = np.where(fixed >= 0, fixed, np.where(draws < q, 0, 1))
            return [ANSWERS[i] for i in pick]
        uni = np.stack([self.draws(q_) for q_ in queries])
        if self.inconsistency is None:
            left_wins = uni[:, 0] < q
        else:  # the held opinion of the pair, flipped by this ask with probability f
            held = [self.pair_draw(left[i], right[i]) for i in range(b)]
            first_wins = np.array([h[0] for h in held]) < np.where([h[1] for h in held], q, 1.0 - q)
            left_wins = first_wins == np.array([h[1] for h in held])
            left_wins ^= uni[:, 2] < self.flip_rate
        pick = np.where(fixed >= 0, fixed, np.where(left_wins, 0, 1))
        if self.fatigue_neither:
            pick = np.where(uni[:, 1] < self.pass_rate_at(number), 3, pick)
        return [ANSWERS[i] for i in pick]

    def answer(self, query: Query) -> Answer:
        return self.answer_batch([query])[0]

    # ------------------------------------------------------------------ comparisons of sets
    def win_rate(self, images_a, images_b, numeral, pairing: str = "all",
                 judgement: str = "considered") -> float:
        """Fraction of decisive judgements in which an image of set a beats one of set b.

        ``pairing="all"`` compares every image of a with every image of b; ``"paired"``
        compares a[i] with b[i] (equal sizes).  ``judgement="considered"`` is the user's
        noise-free opinion: a pair is decisive unless both are illegible (Neither) or the
        utilities are within ``both_threshold`` (Both), and the better one wins (a legible one
        always beats an illegible one).  ``judgement="answers"`` is the expected share of Left
        among the answer model's Left/Right answers, temperature and mistakes included.
        Returns NaN when no pair is decisive."""
        ua, la = self.judge(images_a, numeral)
        ub, lb = self.judge(images_b, numeral)
        if pairing == "all":
            na, nb = len(ua), len(ub)
            ua, la = np.repeat(ua, nb), np.repeat(la, nb)
            ub, lb = np.tile(ub, na), np.tile(lb, na)
        elif pairing == "paired":
            if len(ua) != len(ub):
                raise ValueError(f"paired win rate needs equal sizes; got {len(ua)} and {len(ub)}")
        else:
            raise ValueError(f"pairing must be 'all' or 'paired'; got {pairing!r}")
        if judgement == "answers":
            p = self._answer_probs(ua, ub, la, lb)
            decisive = p[:, 0] + p[:, 1]
            return float(p[:, 0].sum() / decisive.sum()) if decisive.sum() > 0 else float("nan")
        if judgement != "considered":
            raise ValueError(f"judgement must be 'considered' or 'answers'; got {judgement!r}")
        win, lose = self.considered(ua, ub, la, lb)
        n = win.sum() + lose.sum()
        return float(win.sum() / n) if n else float("nan")

    def considered(self, ua, ub, la, lb) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free judgement of pairs from utilities and legibility: (a wins, b wins)."""
        diff = ua - ub
        win = diff > self.both_threshold
        lose = diff < -self.both_threshold
        if self.gated:
            win = np.where(la != lb, la, win & la)
            lose = np.where(la != lb, lb, lose & lb)
        return win, lose

    # ------------------------------------------------------------------ description
    def to_dict(self) -> dict:
        """The user as panel-file data (see ``oracles.panel``)."""
        d = {"name": self.name, "description": self.description, "seed": int(self.seed),
             "temperature": float(self.temperature), "mistake_rate": float(self.mistake_rate),
             "both_threshold": float(self.both_threshold)}
        g = self.gate
        d["gate"] = ({"weight": g.weight, "confident": g.confident, "illegible": g.illegible,
                      "typical_weight": g.typical_weight, "atypical": g.atypical} if g else False)
        for k, off in OFF.items():  # a behaviour is written only when it is on
            v = getattr(self, k)
            if v != off:
                d[k] = float(v)
        if self.taste:
            d["taste"], d["taste_weight"] = self.taste, float(self.taste_weight)
        d["axes"] = {a.measure: {"target": a.target, "weight": a.weight, "scale": a.scale, "units": a.units,
                                 **({"drift": a.drift} if a.drift else {})}
                     for a in self.axes}
        return d

    def summary(self) -> str:
        axes = ", ".join(f"{a.measure} -> {a.target:+g}"
                         f"{' ' + style.MEASUREMENTS[a.measure].unit if a.units == 'raw' else 'z'}"
                         f" (w {a.weight:g})" for a in self.axes)
        return f"{self.name}: {self.description} [{axes}]"


def _bt(delta: np.ndarray, temperature: float, position_bias: float = 0.0) -> np.ndarray:
    """``exp(u1/T) / (exp(u1/T) + exp(u2/T))`` as a function of ``u1 - u2``, overflow-free; a
    position bias ``b`` adds the logit ``2 atanh(b)`` (``(1 + b) / 2`` at equal utilities)."""
    x = np.asarray(delta, np.float64) / (2.0 * temperature)
    return 0.5 * (1.0 + np.tanh(x + math.atanh(position_bias) if position_bias else x))

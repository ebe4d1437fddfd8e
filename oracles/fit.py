"""A panel user fitted to a person's answers by maximum likelihood: a person cloned into an oracle.

Given the pairs a person was shown (both images and the numeral) and the answers they gave,
:func:`fit_user` finds the :class:`oracles.users.OracleUser` under which those answers are most
likely.  The model is the oracle's own answer model (``oracles.users``, rule 5), with one axis
per style measurement of :mod:`oracles.style` in z units of ordinary handwriting (scale 1) and
the default legibility gate:

    u(x)    = -sum_k w_k (sqrt(1 + d_k^2) - 1) - gate(x),   d_k = clip(z_k(x) - t_k, -4, 4)
    P(Left) = (1 - m) * 1/2 (1 + tanh((u_l - u_r) / 2 + atanh(b))) + m / 2

with targets ``t_k``, weights ``w_k >= 0``, mistake rate ``m`` and position bias ``b``: 16
numbers.  The temperature is 1: the answers fix only ``w / T`` (scaling every weight and the
temperature together leaves every probability of a pair of legible images unchanged but for
the gate's fixed slopes), so the fitted weights are in units of the person's temperature.  The
likelihood is that of the Left / Right answers on pairs of two legible images (the gate decides
the others with certainty; a person's answer to them says nothing of taste); it is maximised by
L-BFGS-B (``scipy.optimize``) with the analytic gradient, from several starts (the
pseudo-Huber utility makes the likelihood non-concave in the targets), with a weak Gaussian
prior (``RIDGE``) that keeps a target of weight 0 at 0.  Standard errors come from the observed
information (the Hessian of the negative log-likelihood at the optimum); the axes whose weights
are below two standard errors are dropped and the others refitted, until every axis left stands
(noise fits small weights on every axis, and they would blur the utility gaps that place Both
and Neither).  Both and Neither are
then fitted as thresholds of the fitted utility gap on legible pairs, at the person's rates:
``both_threshold`` is the gap below which lie as many pairs as the person answered Both, and
``skip_threshold`` the gap below which lie as many as they answered Both or Neither (so the clone
gives Both and skips at the person's rates).

:func:`agreement` scores any user on answers: the share of Left / Right answers that the user's
most likely answer (the legible image; else Left iff ``P(Left) >= 1/2``) matches, with a Wilson
95% interval.  :func:`clone` fits on all but a held-out share of the answers, scores the fit on
the held-out ones, and says whether that is better than chance.

The log the answers come from is read by ``python -m studies.clone`` (``oracles`` may not import
the learner's log, ``hitl.log``; see DESIGN.md): this module fits arrays.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np

from hitl.feedback import Answer
from oracles import style
from oracles.images import as_images
from oracles.users import CLIP, Axis, Gate, OracleUser, perceive
from sim.errors import UserError
from sim.seeding import numpy_rng, stream_seed

MEASURES = style.NAMES  # one axis per style measurement
TARGET_BOUND = 6.0  # z units: targets are sought in [-6, 6]
WEIGHT_BOUND = 50.0
BIAS_BOUND = 2.0 * math.atanh(0.999)  # the position bias's logit offset, |2 atanh(b)| for |b| <= 0.999
RIDGE = 0.01  # a weak Gaussian prior, RIDGE * (|t|^2 + |w|^2), against unidentified targets
PER_PARAMETER = 3  # a fit needs at least this many Left / Right answers per fitted number
STARTS = 4


class FitError(UserError, ValueError):
    """Answers that cannot be fitted (too few, or none of the user)."""


@dataclass
class Comparisons:
    """Pairs and their answers: ``left``, ``right`` ``[B, 28, 28]`` float in [0, 1], ``numerals``
    ``[B]`` int, ``answers`` ``[B]`` (``hitl.feedback.Answer``)."""

    left: np.ndarray
    right: np.ndarray
    numerals: np.ndarray
    answers: list

    def __post_init__(self):
        self.left = as_images(self.left)
        self.right = as_images(self.right)
        self.numerals = np.asarray(self.numerals, np.int64).reshape(-1)
        self.answers = [Answer.parse(a) for a in self.answers]
        if not len(self.left) == len(self.right) == len(self.numerals) == len(self.answers):
            raise ValueError(f"{len(self.left)} left images, {len(self.right)} right images, {len(self.numerals)} "
                             f"numerals and {len(self.answers)} answers: one of each per pair")

    def __len__(self):
        return len(self.answers)

    def subset(self, idx) -> "Comparisons":
        idx = np.asarray(idx, np.int64)
        return Comparisons(self.left[idx], self.right[idx], self.numerals[idx], [self.answers[i] for i in idx])

    def counts(self) -> dict[str, int]:
        return {a.value: sum(x is a for x in self.answers) for a in Answer}


@dataclass
class Features:
    """What the fit needs of each pair: z values ``[B, 7]`` of both sides, the fixed gate term
    of both sides, and legibility."""

    zl: np.ndarray
    zr: np.ndarray
    gl: np.ndarray
    gr: np.ndarray
    legible: np.ndarray  # both legible
    left_legible: np.ndarray
    right_legible: np.ndarray


def features(c: Comparisons) -> Features:
    x = np.concatenate([c.left, c.right])
    nums = np.concatenate([c.numerals, c.numerals])
    m, p, atyp = perceive(x, nums)
    ref = style.reference_stats()
    z = np.stack([ref.standardise(k, m[k], nums) for k in MEASURES], 1)
    gate, legible = OracleUser("fit", "the gate alone", axes=(), gate=Gate())._utility(m, p, atyp, nums)
    b = len(c)
    return Features(z[:b], z[b:], gate[:b], gate[b:], legible[:b] & legible[b:], legible[:b], legible[b:])


def _terms(z: np.ndarray, t: np.ndarray):
    """Per-axis ``sqrt(1 + d^2) - 1`` and its derivative in ``t``, ``[B, 7]`` each."""
    raw = z - t
    d = np.clip(np.nan_to_num(raw, nan=CLIP), -CLIP, CLIP)
    root = np.sqrt(1.0 + d * d)
    inside = np.isfinite(raw) & (np.abs(raw) < CLIP)
    return root - 1.0, np.where(inside, -d / root, 0.0)


def _unpack(theta):
    k = (len(theta) - 2) // 2
    return theta[:k], theta[k:2 * k], theta[2 * k], theta[2 * k + 1]


def _delta(t, w, f: Features):
    """``u_l - u_r`` of the fitted utility (style axes of ``t, w`` and the fixed gate term)."""
    hl, _ = _terms(f.zl, t)
    hr, _ = _terms(f.zr, t)
    return -(hl - hr) @ w - (f.gl - f.gr)


def negative_log_likelihood(theta: np.ndarray, f: Features, y: np.ndarray) -> tuple[float, np.ndarray]:
    """``-log L`` of Left (``y = 1``) / Right (``y = 0``) answers and its gradient in
    ``theta = [t (k), w (k), m, beta]`` (``beta = 2 atanh(b)``; ``k`` the columns of ``f.zl``),
    plus the ridge prior."""
    t, w, m, beta = _unpack(theta)
    hl, dhl = _terms(f.zl, t)
    hr, dhr = _terms(f.zr, t)
    delta = -(hl - hr) @ w - (f.gl - f.gr)
    s = 0.5 * (1.0 + np.tanh(0.5 * (delta + beta)))  # the Bradley-Terry probability, eq. 1
    q = np.clip((1.0 - m) * s + 0.5 * m, 1e-12, 1.0 - 1e-12)
    nll = -np.sum(y * np.log(q) + (1.0 - y) * np.log(1.0 - q)) + RIDGE * (t @ t + w @ w)
    dq = -(y / q - (1.0 - y) / (1.0 - q))  # d nll / d q
    da = dq * (1.0 - m) * s * (1.0 - s)  # d nll / d (delta + beta)
    grad_w = -(hl - hr).T @ da + 2 * RIDGE * w
    grad_t = -((dhl - dhr) * w).T @ da + 2 * RIDGE * t
    grad_m = np.sum(dq * (0.5 - s))
    grad_b = np.sum(da)
    return float(nll), np.concatenate([grad_t, grad_w, [grad_m, grad_b]])


def _hessian(theta, f, y, eps=1e-5) -> np.ndarray:
    """The observed information: central differences of the analytic gradient."""
    n = len(theta)
    h = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        up, down = negative_log_likelihood(theta + e, f, y)[1], negative_log_likelihood(theta - e, f, y)[1]
        h[:, i] = (up - down) / (2 * eps)
    return 0.5 * (h + h.T)


@dataclass
class Fit:
    """The maximum-likelihood user and what the fit saw.  ``targets`` and ``weights`` hold every
    measurement; one whose weight was not significant (below ``SIGNIFICANT`` standard errors)
    was dropped (weight 0, target NaN) and the rest refitted."""

    user: OracleUser
    targets: dict[str, float]
    weights: dict[str, float]
    target_se: dict[str, float]  # standard errors from the observed information (NaN: not identified)
    weight_se: dict[str, float]
    mistake_rate: float
    position_bias: float
    mistake_se: float
    position_bias_se: float  # of b = tanh(beta / 2), by the delta method
    answers: int  # Left / Right answers between legible images: the likelihood's
    log_likelihood: float


SIGNIFICANT = 2.0  # an axis is kept when its weight is at least this many standard errors


def _threshold(gap: np.ndarray, share: float) -> float:
    """The gap below which a ``share`` of the pairs lie: where the answer model's rule ``gap <=
    thr`` gives the person's rate of that answer (0: the person never gave it)."""
    if share <= 0.0 or not len(gap):
        return 0.0
    return float(np.quantile(gap, min(share, 1.0), method="inverted_cdf"))


def _columns(f: Features, keep: np.ndarray, rows=slice(None)) -> Features:
    return Features(f.zl[rows][:, keep], f.zr[rows][:, keep], f.gl[rows], f.gr[rows], f.legible[rows],
                    f.left_legible[rows], f.right_legible[rows])


def _one_blas_thread():
    """BLAS on one thread while fitting: its threads cost L-BFGS-B's small products 10x on
    shared cores (threadpoolctl, where installed)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn (mlxtend)
        return contextlib.nullcontext()
    return threadpool_limits(1)


def _maximise(fd: Features, y: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray, float]:
    """(theta, standard errors, -log L at the optimum) of the best of ``STARTS`` L-BFGS-B runs."""
    with _one_blas_thread():
        return _maximise_here(fd, y, rng)


def _maximise_here(fd: Features, y: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray, float]:
    from scipy.optimize import minimize

    k = fd.zl.shape[1]
    bounds = [(-TARGET_BOUND, TARGET_BOUND)] * k + [(0.0, WEIGHT_BOUND)] * k + [(0.0, 0.99), (-BIAS_BOUND, BIAS_BOUND)]
    starts = [np.concatenate([np.zeros(k), np.ones(k), [0.05, 0.0]])]
    starts += [np.concatenate([rng.uniform(-3, 3, k), np.ones(k), [0.05, 0.0]]) for _ in range(STARTS - 1)]
    best = None
    for x0 in starts:
        r = minimize(negative_log_likelihood, x0, args=(fd, y), jac=True, method="L-BFGS-B", bounds=bounds,
                     options={"maxiter": 2000})
        if best is None or r.fun < best.fun:
            best = r
    theta = best.x
    free = np.array([lo < v < hi for v, (lo, hi) in zip(theta, bounds)])  # at a bound: no standard error
    se = np.full(len(theta), np.nan)
    try:
        cov = np.linalg.inv(_hessian(theta, fd, y)[np.ix_(free, free)])
        se[free] = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        pass
    return theta, se, float(best.fun)


def fit_user(c: Comparisons, name: str, description: str | None = None, seed: int = 0) -> Fit:
    """The maximum-likelihood panel user for answers ``c`` (see module doc)."""
    f = features(c)
    ans = np.array([a.value for a in c.answers])
    decisive = f.legible & np.isin(ans, ("left", "right"))
    k = len(MEASURES)
    n_params = 2 * k + 2
    need = PER_PARAMETER * n_params
    if decisive.sum() < need:
        raise FitError(f"{name}: {int(decisive.sum())} Left/Right answers between legible images; a fit of "
                       f"{n_params} numbers needs at least {need}")
    y = (ans[decisive] == "left").astype(np.float64)
    rng = numpy_rng(seed, name, "fit starts")
    keep = np.ones(k, bool)
    while True:  # drop the axes the answers do not support, refit the rest, until all stand
        theta, se, nll = _maximise(_columns(f, keep, decisive), y, rng)
        kk = int(keep.sum())
        w, w_se = theta[kk:2 * kk], se[kk:2 * kk]
        significant = np.nan_to_num(w_se, nan=np.inf) * SIGNIFICANT <= w
        if significant.all() or not significant.any():
            break
        keep[np.flatnonzero(keep)[~significant]] = False
    kk = int(keep.sum())
    t, w = np.full(k, np.nan), np.zeros(k)
    t_se, w_se = np.full(k, np.nan), np.full(k, np.nan)
    t[keep], w[keep], t_se[keep], w_se[keep] = theta[:kk], theta[kk:2 * kk], se[:kk], se[kk:2 * kk]
    m, beta = theta[2 * kk], theta[2 * kk + 1]
    bias = float(np.tanh(beta / 2.0))
    axes = tuple(Axis(mm, target=float(np.round(tt, 4)), weight=float(np.round(ww, 4)))
                 for mm, tt, ww, on in zip(MEASURES, t, w, keep) if on and ww >= 1e-4)
    if not axes:  # no taste at all: one axis of weight 0 keeps the user valid
        axes = (Axis(MEASURES[0], target=0.0, weight=0.0),)
    # Both and Neither: thresholds of the fitted utility gap on legible pairs
    gap = np.abs(_delta(theta[:kk], theta[kk:2 * kk], _columns(f, keep)))[f.legible]
    on = ans[f.legible]
    both = _threshold(gap, float(np.mean(on == "both")))
    skip = _threshold(gap, float(np.mean(np.isin(on, ("both", "neither"))))) if (on == "neither").any() else 0.0
    skip = skip if skip > both else 0.0
    if description is None:
        description = f"fitted by maximum likelihood to {int(decisive.sum())} Left/Right answers of {name}"
    user = OracleUser(name, description, axes=axes, temperature=1.0, mistake_rate=float(np.round(m, 4)),
                      position_bias=float(np.round(bias, 4)), both_threshold=float(np.round(both, 4)),
                      skip_threshold=float(np.round(skip, 4)), seed=stream_seed(name))
    as_dict = lambda v: dict(zip(MEASURES, map(float, v)))  # noqa: E731
    bias_se = float(se[2 * kk + 1] * 0.5 * (1.0 - bias * bias))  # d tanh(beta/2) / d beta
    return Fit(user, as_dict(t), as_dict(w), as_dict(t_se), as_dict(w_se), float(m), bias, float(se[2 * kk]), bias_se,
               int(decisive.sum()), -nll)


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95% interval of a binomial share ``k / n``."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


@dataclass
class Agreement:
    share: float
    low: float
    high: float
    answers: int  # Left / Right answers scored

    @property
    def better_than_chance(self) -> bool:
        return self.low > 0.5

    def __str__(self):
        return f"{self.share:.3f} [{self.low:.3f}, {self.high:.3f}] on {self.answers} Left/Right answers"


def predicts_left(user: OracleUser, c: Comparisons) -> np.ndarray:
    """The user's most likely answer to each pair between Left and Right: the legible image if
    only one is; else Left iff ``P(Left) >= 1/2`` (rule 5, mistakes and position bias included)."""
    ul, ll = user.judge(c.left, c.numerals)
    ur, lr = user.judge(c.right, c.numerals)
    fixed, q = user._rules(ul, ur, ll, lr)
    return np.where(user.gated & (ll != lr), ll, q >= 0.5)


def agreement(user: OracleUser, c: Comparisons) -> Agreement:
    """Share of ``c``'s Left / Right answers that the user's most likely answer matches."""
    ans = np.array([a.value for a in c.answers])
    lr = np.isin(ans, ("left", "right"))
    if not lr.any():
        return Agreement(float("nan"), float("nan"), float("nan"), 0)
    hit = predicts_left(user, c.subset(np.flatnonzero(lr))) == (ans[lr] == "left")
    k, n = int(hit.sum()), int(lr.sum())
    return Agreement(k / n, *wilson(k, n), n)


def split(n: int, held_out: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(fit, held-out) indices of ``n`` answers: a seeded random ``held_out`` share held out."""
    if not 0.0 < held_out < 1.0:
        raise FitError(f"held_out must lie in (0, 1); got {held_out}")
    order = numpy_rng(seed, "held out").permutation(n)
    k = max(1, int(round(n * held_out)))
    return np.sort(order[k:]), np.sort(order[:k])


@dataclass
class Clone:
    fit: Fit  # fitted on the answers not held out
    held_out: Agreement  # the fit's agreement with the held-out answers
    fitted_on: int
    counts: dict

    def verdict(self) -> str:
        a = self.held_out
        if not a.answers:
            return "no Left/Right answer was held out: agreement unknown"
        if a.better_than_chance:
            return f"held-out agreement {a}: better than chance"
        return (f"held-out agreement {a}: no better than chance (0.5 lies in the interval): the style "
                "measurements do not explain these answers")


def clone(c: Comparisons, name: str, held_out: float = 0.25, seed: int = 0, description: str | None = None) -> Clone:
    """Fit on all but a held-out share of the answers; score the fit on the held-out ones."""
    if not len(c):
        raise FitError(f"{name}: no answers to fit")
    train, test = split(len(c), held_out, seed)
    fit = fit_user(c.subset(train), name, description, seed)
    return Clone(fit, agreement(fit.user, c.subset(test)), len(train), c.counts())

"""The end-of-study satisfaction survey (paper 000, Table 2: Poor / Fair / Good).

At the end of the experiment paper 000 asked each participant whether the robot's writing met
their expectations.  An oracle answers from its own judgement: it compares the final writing
of the model trained with its preferences against a reference (the study passes the writing
of the framework without the preference network, the paper's comparison) and rates

* **Poor** when most of the final writing is illegible to it (legible share < ``legible_min``,
  default 0.5) or when it prefers the reference at least as often as the final writing
  (win rate < ``fair_min``, default 0.5): training with its preferences did not help;
* **Good** when it prefers the final writing in at least ``good_min`` (default 0.7) of its
  decisive all-pairs comparisons, the study's criterion of learned taste;
* **Fair** otherwise: a preference for the final writing, but not a clear one.

The win rate is :meth:`OracleUser.win_rate` with all pairs and the considered (noise-free)
judgement.  Pooled over numerals (:func:`survey_numerals`), wins and decisive comparisons are
summed over the numerals before dividing.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from oracles.images import as_images
from oracles.users import OracleUser

RATINGS = ("Poor", "Fair", "Good")
GOOD_MIN = 0.7
FAIR_MIN = 0.5
LEGIBLE_MIN = 0.5


@dataclass(frozen=True)
class SurveyResult:
    rating: str  # "Poor", "Fair" or "Good"
    win_rate: float  # share of decisive comparisons the final writing wins, [0, 1] (NaN: none)
    legible: float  # share of the final writing the user can read, [0, 1]
    decisive: int  # number of decisive comparisons behind win_rate


def _tally(user: OracleUser, final, reference, numeral) -> tuple[int, int, int, int]:
    """(wins, decisive comparisons, legible finals, finals) of one numeral, all pairs."""
    fa, fb = as_images(final), as_images(reference)
    if len(fa) == 0 or len(fb) == 0:
        raise ValueError("the survey needs at least one final and one reference image")
    ua, la = user.judge(fa, numeral)
    ub, lb = user.judge(fb, numeral)
    na, nb = len(ua), len(ub)
    win, lose = user.considered(np.repeat(ua, nb), np.tile(ub, na), np.repeat(la, nb), np.tile(lb, na))
    return int(win.sum()), int(win.sum() + lose.sum()), int(la.sum()), na


def verdict(wins: int, decisive: int, legible: int, total: int, good_min: float, fair_min: float,
            legible_min: float) -> SurveyResult:
    """The rating rule of the module doc applied to the counts of a survey."""
    rate = wins / decisive if decisive else float("nan")
    share = legible / total
    if share < legible_min or not decisive or rate < fair_min:
        rating = "Poor"
    elif rate >= good_min:
        rating = "Good"
    else:
        rating = "Fair"
    return SurveyResult(rating, rate, share, decisive)


def survey_details(user: OracleUser, final_images, reference_images, numeral: int,
                   good_min: float = GOOD_MIN, fair_min: float = FAIR_MIN,
                   legible_min: float = LEGIBLE_MIN) -> SurveyResult:
    """The survey for one numeral with the evidence behind the rating."""
    return verdict(*_tally(user, final_images, reference_images, numeral), good_min, fair_min, legible_min)


def survey(user: OracleUser, final_images, reference_images, numeral: int, **thresholds) -> str:
    """``"Poor"``, ``"Fair"`` or ``"Good"``: the user's verdict on its final writing of a numeral."""
    return survey_details(user, final_images, reference_images, numeral, **thresholds).rating


def survey_numerals(user: OracleUser, finals: Mapping[int, np.ndarray], references: Mapping[int, np.ndarray],
                    good_min: float = GOOD_MIN, fair_min: float = FAIR_MIN,
                    legible_min: float = LEGIBLE_MIN) -> SurveyResult:
    """One verdict over several numerals (``{numeral: images}``), comparisons pooled."""
    missing = sorted(set(finals) ^ set(references))
    if missing:
        raise ValueError(f"finals and references must cover the same numerals; unmatched: {missing}")
    if not finals:
        raise ValueError("the survey needs at least one numeral")
    tot = np.zeros(4, np.int64)
    for n in sorted(finals):
        tot += _tally(user, finals[n], references[n], n)
    return verdict(*map(int, tot), good_min, fair_min, legible_min)

"""The feedback interface (DESIGN decision 5): a pair of images with context in, one answer out.

This is the only part of ``hitl`` that a user-side package (``oracles``) may import.  A source
answers a :class:`Query` with an :class:`Answer`; the learner turns answers into the Bernoulli
parameter ``mu`` of paper 000 (Algorithm 1, lines 6-14): Left -> 1, Right -> 0, Both -> 0.5,
Neither -> the pair is dropped.  Three kinds of source implement it: oracle users
(``oracles``), the terminal prompt (``hitl.ask``) and replay from the comparison log.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, Sequence, runtime_checkable

import numpy as np


class Answer(str, enum.Enum):
    LEFT = "left"
    RIGHT = "right"
    BOTH = "both"
    NEITHER = "neither"

    @property
    def mu(self) -> float | None:
        """Algorithm 1, lines 7-14: mu = 1, 0, 0.5, or None (Neither: abandon the pair)."""
        return _MU[self]

    @classmethod
    def parse(cls, value) -> "Answer":
        if isinstance(value, Answer):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ValueError(f"unknown answer {value!r}; expected one of "
                             f"{', '.join(a.value for a in cls)}") from None


_MU = {Answer.LEFT: 1.0, Answer.RIGHT: 0.0, Answer.BOTH: 0.5, Answer.NEITHER: None}


@dataclass
class Query:
    """One pair comparison as a person sees it: two written numerals and the context."""

    left: np.ndarray  # [1, 28, 28] or [28, 28] float in [0, 1], white ink on black
    right: np.ndarray
    user: str  # who is asked
    numeral: int  # the numeral both images should show
    iteration: int = 0  # Algorithm 2's iteration i
    run: str = ""  # which training run asks
    index: int = 0  # k in Algorithm 1 (0..K-1) within this iteration
    extra: dict = field(default_factory=dict)  # e.g. trajectories, writer settings


@runtime_checkable
class FeedbackSource(Protocol):
    """Anything that answers pair comparisons: an oracle user, a person, a replayed log."""

    name: str  # the user's name as stored in the log
    kind: str  # "oracle", "human" or "replay": the log's `source` column

    def answer(self, query: Query) -> Answer: ...


def answer_all(source: FeedbackSource, queries: Sequence[Query]) -> list[Answer]:
    """Answer many queries; sources that can vectorise provide ``answer_batch``."""
    batch = getattr(source, "answer_batch", None)
    if batch is not None:
        return [Answer.parse(a) for a in batch(list(queries))]
    return [Answer.parse(source.answer(q)) for q in queries]

"""The feedback interface (DESIGN decision 5): a pair of images with context in, one answer out.

This is the only part of ``hitl`` that a user-side package (``oracles``) may import.  A source
answers a :class:`Query` with an :class:`Answer`; the learner turns answers into the Bernoulli
parameter ``mu`` of paper 000 (Algorithm 1, lines 6-14): Left -> 1, Right -> 0, Both -> 0.5,
Neither -> the pair is dropped.  Three kinds of source implement it: oracle users
(``oracles``), the terminal prompt (``hitl.terminal``) and replay from the comparison log.

A source answers in one of three ways, and :func:`answer_all` asks each the way it prefers:

* ``answer(query)``: one pair at a time (every source has it);
* ``answer_batch(queries)``: many at once (a synthetic user vectorises);
* ``answer_round(queries, given)``: interactively, as a stream of events, :class:`Given`
  (an answer to pair ``index``) and :class:`Retracted` (the person took back their answer to
  pair ``index``: undo), until every pair has an answer.  ``given`` holds answers already
  known (e.g. from a log after a restart), which the source does not ask again but may let
  the person take back.  Whoever consumes the stream decides what to do with each event: the
  comparison log (``hitl.log.LoggedSource``) commits each one the moment it arrives, so no
  source needs to know that it is logged.

What is shown is 8-bit (:func:`quantize`): a screen shows grey levels, the log keeps them, and
the learner trains on exactly what was shown.

A user's name (:func:`check_user_name`) keys the runs, the log, the lock of a person's session
and the report, and is shown on the terminal: 1 to 32 ASCII letters, digits, ``_``, ``-`` and
``.``, starting with a letter or digit (no ``/``, commas, spaces or control characters).
"""
from __future__ import annotations

import enum
import re
from contextlib import closing
from dataclasses import dataclass, field
from typing import Iterator, Protocol, Sequence, runtime_checkable

import numpy as np


USER_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}")
USER_NAME_RULE = "1-32 ASCII letters, digits, '_', '-' or '.', starting with a letter or digit"


def check_user_name(name) -> str:
    """``name`` if it is a safe user name (see module doc), else :class:`ValueError` saying why."""
    if not isinstance(name, str) or USER_NAME.fullmatch(name) is None:
        raise ValueError(f"user name {name!r} is not allowed: a name is {USER_NAME_RULE}")
    return name


def quantize(image) -> np.ndarray:
    """What a screen shows and the log keeps: 8-bit grey levels, back to float32 ``[1, 28, 28]``."""
    a = np.asarray(image, dtype=np.float32).reshape(-1, 28, 28)[:1]
    return (np.round(np.clip(a, 0, 1) * 255) / 255).astype(np.float32)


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
    number: int = 0  # this pair's place (1-based) among the pairs the learner asks this user; 0: not counted
    total: int = 0  # how many pairs the learner will ask this user in all (0: not known)


@dataclass(frozen=True)
class Given:
    """An event of :meth:`answer_round`: the answer to ``queries[index]``."""

    index: int
    answer: "Answer"


@dataclass(frozen=True)
class Retracted:
    """An event of :meth:`answer_round`: the answer to ``queries[index]`` is taken back (undo);
    the pair will be answered again later in the stream."""

    index: int


@runtime_checkable
class FeedbackSource(Protocol):
    """Anything that answers pair comparisons: an oracle user, a person, a replayed log."""

    name: str  # the user's name as stored in the log
    kind: str  # "oracle", "human" or "replay": the log's `source` column

    def answer(self, query: Query) -> Answer: ...


@runtime_checkable
class InteractiveSource(FeedbackSource, Protocol):
    """A source that answers a round as a stream of :class:`Given` / :class:`Retracted` events."""

    def answer_round(self, queries: Sequence[Query],
                     given: Sequence["Answer | None"]) -> Iterator[Given | Retracted]: ...


def answers_of_round(events: Iterator[Given | Retracted], given: Sequence["Answer | None"]) -> list["Answer | None"]:
    """Apply a stream of round events to the answers known before it; returns the answers."""
    out = list(given)
    with closing(events):  # an error here still ends the round (a terminal leaves its key mode)
        for event in events:
            out[event.index] = Answer.parse(event.answer) if isinstance(event, Given) else None
    return out


def answer_all(source: FeedbackSource, queries: Sequence[Query]) -> list[Answer]:
    """Answer many queries, the way the source prefers: a round of events, a batch, or one by one."""
    queries = list(queries)
    if isinstance(source, InteractiveSource):
        answers = answers_of_round(source.answer_round(queries, [None] * len(queries)), [None] * len(queries))
        if None in answers:
            raise RuntimeError(f"{source.name}'s round ended with unanswered pairs")
        return answers
    batch = getattr(source, "answer_batch", None)
    if batch is not None:
        return [Answer.parse(a) for a in batch(queries)]
    return [Answer.parse(source.answer(q)) for q in queries]

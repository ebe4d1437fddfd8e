"""One preference round of Algorithm 1 (paper 000, lines 4-17), in named parts.

In the manner of imitation's ``preference_comparisons`` (fragmenter, gatherer, preference
model, reward trainer), a round is:

1. **select** (line 5, the fragmenter): which K pairs of each run's N images to show,
   :func:`hitl.selection.select_pairs` (at random, or where the preference model's ensemble
   disagrees most);
2. **gather** (lines 6-14, the gatherer): each pair becomes a :class:`~hitl.feedback.Query`
   (8-bit images, as a screen shows them), every user's queries go to that user's feedback
   source in one call, and the answers come back (Neither: the pair is dropped);
3. **add** the answered pairs to the preference model's data (Algorithm 1's D and M);
4. **train** (line 16, the reward trainer): ``model.fit`` on eq. 2.

:class:`PreferenceRound` does the four for the P preference runs of a stack at once.
Algorithm 2 runs one every S iterations after H; the study's query-efficiency experiment runs
the same rounds on a fixed pool of writing.  The model is any :class:`~hitl.preference.PreferenceModel`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import torch

from hitl.clock import PartClock
from hitl.feedback import FeedbackSource, Query, answer_all, quantize
from hitl.preference import PreferenceModel
from hitl.selection import check_selection, select_pairs, uses_scores


@dataclass(frozen=True)
class Asker:
    """Who is asked for one preference run: the run's name, its user and numeral."""

    run: str
    user: str
    numeral: int


class PreferenceRound:
    """Select, gather, add and train for P preference runs (Algorithm 1, lines 4-17).

    Args:
        model: the preference model H of the P runs.
        sources: each user's feedback source (wrapped by the log, if any, from outside).
        askers: per preference run ``p``, who is asked (:class:`Asker`).
        K: pairs per run and round; ``selection``: ``"random"`` (the paper) or ``"active"``.
        h_steps, h_batch, h_replay: how H is trained after each round (``HitlConfig``).
    """

    def __init__(self, model: PreferenceModel, sources: Mapping[str, FeedbackSource], askers: Sequence[Asker],
                 K: int, selection: str = "active", h_steps: int = 20, h_batch: int = 32, h_replay: bool = True):
        check_selection(selection)
        missing = sorted({a.user for a in askers} - set(sources))
        if missing:
            raise ValueError(f"no feedback source for user(s): {', '.join(missing)}")
        self.model, self.sources, self.askers = model, sources, list(askers)
        self.K, self.selection = int(K), selection
        self.h_steps, self.h_batch, self.h_replay = int(h_steps), int(h_batch), bool(h_replay)
        self.clock = PartClock()  # CPU seconds of select, gather (users and log) and fit

    def __call__(self, iteration: int, images: torch.Tensor, rngs: Sequence[np.random.Generator],
                 fit_generator: torch.Generator, trajectories: torch.Tensor | None = None,
                 round_index: int = 0, rounds: int = 0) -> dict:
        """One round on the writing ``images [P, n, 1, 28, 28]`` of the P runs (and their
        ``trajectories [P, n, N_p, 3]``, kept with the answers).  ``rngs[p]`` draws run p's
        pairs; ``fit_generator`` H's minibatches.  ``round_index`` of ``rounds`` numbers the
        queries for a person's progress line.  Returns the answers asked and H's accuracy."""
        with self.clock("select"):
            queries = self.select(iteration, images, rngs, trajectories)
        with self.clock("gather"):
            new = self.gather_and_add(queries, round_index, rounds)
        with self.clock("fit"):
            acc = self.model.fit(self.h_steps, self.h_batch, fit_generator, only=None if self.h_replay else new)
        return {"answers": sum(len(q) for q in queries.values()), "h_accuracy": acc}

    # -- 1. select (line 5) -------------------------------------------------------------------
    def select(self, iteration: int, images: torch.Tensor, rngs, trajectories=None) -> dict[str, list]:
        """Each user's queries, ``{user: [(p, Query), ...]}`` in run order."""
        members = self.model.member_scores(images) if uses_scores(self.selection) else None
        n = images.shape[1]
        queries: dict[str, list[tuple[int, Query]]] = {}
        for p, who in enumerate(self.askers):
            pairs = select_pairs(self.selection, n, self.K, rngs[p], None if members is None else members[p])
            for k, (a, b) in enumerate(pairs):
                extra = {} if trajectories is None else {"left_traj": trajectories[p, a].numpy(),
                                                         "right_traj": trajectories[p, b].numpy()}
                q = Query(left=quantize(images[p, a]), right=quantize(images[p, b]), user=who.user,
                          numeral=who.numeral, iteration=iteration, run=who.run, index=k, extra=extra)
                queries.setdefault(who.user, []).append((p, q))
        return queries

    # -- 2-3. gather (lines 6-14) and add ------------------------------------------------------
    def gather_and_add(self, queries: dict[str, list], round_index: int = 0, rounds: int = 0) -> list[list[int]]:
        """Ask every user their round's pairs in one call; add each decisive or Both answer
        (Neither abandons the pair, line 14).  Returns, per run, the indices of the new pairs."""
        new: list[list[int]] = [[] for _ in self.askers]
        for user, items in queries.items():
            per_round = len(items)
            for j, (_, q) in enumerate(items):  # the person's progress: answer 37 of 290
                q.number, q.total = round_index * per_round + j + 1, rounds * per_round
            answers = answer_all(self.sources[user], [q for _, q in items])
            for (p, q), ans in zip(items, answers):
                if ans.mu is None:  # Algorithm 1, line 14: Neither -> abandon the pair
                    continue
                new[p].append(self.model.count(p))
                self.model.add(p, q.left, q.right, ans.mu)
        return new

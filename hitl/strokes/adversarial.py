"""What the learners of papers 001 and 002 share: a generator G that writes through the robot, a
discriminator D that tells written strokes from real ones, and the two steps of their Algorithm 1.

* Reward: D's output on the image of a written stroke, ``D(x) = sigmoid(logit)`` in (0, 1)
  (001 section II-A, 002 section 2.4).
* g-step (001 eqs. 7-10, 002 eqs. 13-15): REINFORCE, ``grad E[log p(stroke) * reward]``.  Both
  papers print the loss without the sign that gradient *ascent* needs (minimising it as printed
  would lower the reward), so the loss here is its negative: ``-mean(log_prob * advantage)``.
  The advantage is the reward with a batch baseline (:data:`BASELINES`): ``"none"`` is the
  papers' objective as printed; ``"mean"`` subtracts the batch's mean reward (REINFORCE with a
  baseline: the same gradient in expectation, less variance); ``"normalised"`` (the default)
  also divides by the batch's standard deviation, which keeps the step size steady when D grows
  confident and every reward shrinks towards 0 (with the raw reward G then learns almost
  nothing, and at a low learning rate it stalls altogether).
* d-step (001 eq. 6, 002 eq. 12 as intended): ``-E[log D(x)] - E[log(1 - D(written))]`` from
  logits (the stable form), on as many freshly written strokes as real images.

A learner subclasses :class:`AdversarialLearner` and supplies G, D, ``g_step`` (its rollout,
then :meth:`~AdversarialLearner.reinforce_loss` and :meth:`~AdversarialLearner.ascend`),
``fakes`` (images of fresh strokes for the d-step) and ``generate`` (a :class:`Written` batch).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sim.seeding import torch_generator

BASELINES = ("none", "mean", "normalised")


@dataclass
class AdversarialHyper:
    """What both learners' settings hold: the batch and the baseline (subclasses add their
    paper's sizes and learning rates ``lr_g``, ``lr_d``)."""

    batch: int = 64  # strokes per g-step; fake images per d-step equal the real ones
    baseline: str = "normalised"

    def __post_init__(self):
        if self.baseline not in BASELINES:
            raise ValueError(f"unknown baseline {self.baseline!r}; choose one of {', '.join(BASELINES)}")
        self.check_positive("batch")

    def check_positive(self, *names: str) -> None:
        for name in names:
            if getattr(self, name) < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be positive; got {getattr(self, name)}")


def advantage(rewards: torch.Tensor, baseline: str) -> torch.Tensor:
    """The rewards with the batch baseline ``baseline`` (see the module docstring)."""
    if baseline == "none":
        return rewards
    if baseline == "mean":
        return rewards - rewards.mean()
    return (rewards - rewards.mean()) / (rewards.std() + 1e-6)


@dataclass
class Written:
    """A batch of strokes the robot wrote: the points it was given and the W(.) images."""

    points: np.ndarray  # [B, n, 3] (x, y, pressure) in paper units, as given to the robot
    images: np.ndarray  # [B, 1, 28, 28] W(.) of each stroke: what D and the judge see


class AdversarialLearner:
    """G, D and their Adam optimisers for one stroke type; ``write`` is the robot plus W(.).

    The seed fixes G's and D's initial weights (``torch.manual_seed``) and the learner's own
    random stream ``gen`` (:func:`sim.seeding.torch_generator` of the seed and ``"training"``)
    that every training draw takes its numbers from."""

    def __init__(self, write, hp, seed: int, make_g: Callable[[], nn.Module], make_d: Callable[[], nn.Module],
                 fused: bool = False):
        self.hp = hp
        self.write = write
        torch.manual_seed(seed)
        self.gen = torch_generator(seed, "training")
        self.G = make_g()
        self.D = make_d()
        kw = {"fused": True} if fused else {}  # fused: one kernel over all of G's parameters
        self.opt_g = torch.optim.Adam(self.G.parameters(), lr=hp.lr_g, **kw)
        self.opt_d = torch.optim.Adam(self.D.parameters(), lr=hp.lr_d, betas=(0.5, 0.999), **kw)

    # ---------------------------------------------------------------- what a learner supplies

    def fakes(self, n: int) -> torch.Tensor:
        """Images ``[n, 1, 28, 28]`` of ``n`` freshly written strokes (the d-step's fakes)."""
        raise NotImplementedError

    def generate(self, n: int, gen: torch.Generator | None = None) -> Written:
        """``n`` strokes from the current G (``gen``: evaluation's own random numbers)."""
        raise NotImplementedError

    def g_step(self) -> dict:
        raise NotImplementedError

    # ---------------------------------------------------------------- shared

    @torch.no_grad()
    def reward(self, images) -> torch.Tensor:
        """D's output on written strokes' images, in (0, 1): the reward."""
        return torch.sigmoid(self.D(torch.as_tensor(images)))

    def reinforce_loss(self, rewards: torch.Tensor, log_prob: torch.Tensor) -> torch.Tensor:
        """Minus the papers' policy-gradient objective: ``-mean(log_prob * advantage)``."""
        return -(log_prob * advantage(rewards, self.hp.baseline)).mean()

    def ascend(self, loss: torch.Tensor, rewards: torch.Tensor) -> dict:
        """One optimiser step of G on ``loss``; the g-step's numbers."""
        self.opt_g.zero_grad()
        loss.backward()
        self.opt_g.step()
        return {"reward": float(rewards.mean()), "g_loss": float(loss.detach())}

    def d_loss(self, real: torch.Tensor, fake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``-E[log D(x)] - E[log(1 - D(fake))]`` from logits; D's mean output on both."""
        lr, lf = self.D(real), self.D(fake)
        loss = F.binary_cross_entropy_with_logits(lr, torch.ones_like(lr)) + \
            F.binary_cross_entropy_with_logits(lf, torch.zeros_like(lf))
        return loss, torch.sigmoid(lr).mean(), torch.sigmoid(lf).mean()

    def d_step(self, real: torch.Tensor) -> dict:
        """One d-step: as many freshly written strokes as real images, one update of D."""
        loss, d_real, d_fake = self.d_loss(real, self.fakes(len(real)))
        self.opt_d.zero_grad()
        loss.backward()
        self.opt_d.step()
        return {"d_loss": float(loss.detach()), "d_real": float(d_real.detach()), "d_fake": float(d_fake.detach())}

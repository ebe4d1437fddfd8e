"""The learner of paper 001: a GAN whose generator drives a writing robot (sections II-B to II-D).

* Generator G (section II-C): an MLP from noise ``Z`` (128-d, uniform in [-1, 1], section III)
  through ``128 * T_N`` hidden units to ``N_output = 784 T_N + R_N T_N`` outputs (eq. 1): for
  each of the ``T_N = 5`` trajectory points a softmax over the 784 pixel positions of the 28x28
  frame (eq. 2) and a softmax over ``R_N = 20`` width levels (eq. 3).
* Sampling: each point's position and width are drawn from their softmaxes (Algorithm 1,
  lines 6-11); position ``j`` is the centre of pixel ``(j // 28, j % 28)`` and width level
  ``i`` (0-based) presses the brush with pressure ``(i + 1) * 5 / R_N`` (eq. 11: the press depth
  ``tau`` comes from the sampled level).  The robot writes the five points in order, W(.) turns
  the board into a 28x28 image.
* Discriminator D (section II-B): an MLP 784-128-1 with a sigmoid output, trained by eq. 6.
* Policy gradient (eqs. 7-10): the reward of a stroke is D's output on its image; G ascends
  ``E[grad log prod_i G(z)_i * D(W(G(z)))]`` (eq. 9), where ``G(z)_i`` is the probability of the
  i-th point (its sampled position and its sampled width).  Eq. 7 is written as a loss without
  its sign; minimising it would *lower* the reward, so the loss here is its negative, as
  eqs. 8-10 (gradient ascent on J) intend.  ``baseline="none"`` is eq. 9 literally;
  ``"mean"`` subtracts the batch's mean reward (REINFORCE with a baseline: the same gradient in
  expectation, less variance); ``"normalised"`` (the default) also divides by the batch's
  standard deviation, which keeps the step size steady when D grows confident and every reward
  shrinks towards 0 (with the raw reward G then learns almost nothing, and at a low learning
  rate it stalls altogether).

The learner sees the robot only through ``write``: trajectories ``[B, T_N, 3]`` in, images
``[B, 1, 28, 28]`` out (any :class:`sim.writers.Writer`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sim.trajectory import P_MAX

BASELINES = ("none", "mean", "normalised")


@dataclass
class GanHyper:
    """Paper 001's sizes (sections II-B, II-C, III) and the optimiser settings."""

    Z: int = 128  # noise dimension (section II-C)
    T_N: int = 5  # trajectory points (section II-C)
    R_N: int = 20  # width levels (eq. 1)
    K: int = 784  # pixel positions of the 28x28 frame (eq. 2)
    d_hidden: int = 128  # D: 784-128-1 (section II-B)
    batch: int = 64  # strokes per g-step; fake images per d-step equal the real ones
    lr_g: float = 5e-4  # Adam (section II-D names Adam and RMSprop)
    lr_d: float = 2e-4
    baseline: str = "normalised"
    entropy_bonus: float = 0.0  # 0 = the paper's objective

    def __post_init__(self):
        if self.baseline not in BASELINES:
            raise ValueError(f"unknown baseline {self.baseline!r}; choose one of {', '.join(BASELINES)}")
        for name in ("Z", "T_N", "R_N", "d_hidden", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"GanHyper.{name} must be positive; got {getattr(self, name)}")
        if self.K != 784:
            raise ValueError("K is the 784 pixel positions of the 28x28 frame (eq. 2)")


class StrokeGenerator(nn.Module):
    """G: z (Z) -> 128 T_N hidden -> logits of T_N position softmaxes (784) and width softmaxes
    (R_N), eq. 1."""

    def __init__(self, hp: GanHyper):
        super().__init__()
        self.hp = hp
        self.hidden = nn.Linear(hp.Z, 128 * hp.T_N)
        self.out = nn.Linear(128 * hp.T_N, hp.K * hp.T_N + hp.R_N * hp.T_N)  # eq. 1

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = F.relu(self.hidden(z))
        o = self.out(h)
        t = self.hp.T_N
        pos = o[:, : self.hp.K * t].view(-1, t, self.hp.K)  # eq. 2 logits
        wid = o[:, self.hp.K * t:].view(-1, t, self.hp.R_N)  # eq. 3 logits
        return pos, wid


class StrokeDiscriminator(nn.Module):
    """D: MLP 784-128-1 (section II-B); returns the logit, ``sigmoid`` of it is D(x)."""

    def __init__(self, hidden: int = 128):
        super().__init__()
        self.fc1 = nn.Linear(784, hidden)
        self.fc2 = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.leaky_relu(self.fc1(x.flatten(1)), 0.2)).squeeze(-1)


def positions_to_xy(idx: torch.Tensor) -> torch.Tensor:
    """Pixel index j of the 28x28 frame -> paper units (x, y) of its centre."""
    return torch.stack([(idx % 28).float() + 0.5, (idx // 28).float() + 0.5], -1)


def widths_to_pressure(level: torch.Tensor, r_n: int) -> torch.Tensor:
    """Width level i in 0..R_N-1 -> brush pressure (i + 1) P_MAX / R_N (eq. 11's tau)."""
    return (level.float() + 1.0) * (P_MAX / r_n)


def sample_categorical(logits: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """One draw from each softmax ``[..., K]`` by inverse CDF (much faster than multinomial)."""
    c = F.softmax(logits, -1).cumsum(-1)
    u = torch.rand(c.shape[:-1] + (1,), generator=gen, dtype=c.dtype) * c[..., -1:]
    return torch.searchsorted(c, u).squeeze(-1).clamp_max(logits.shape[-1] - 1)


@dataclass
class Sample:
    z: torch.Tensor  # [B, Z]
    positions: torch.Tensor  # [B, T_N] pixel indices
    widths: torch.Tensor  # [B, T_N] width levels
    trajectory: np.ndarray  # [B, T_N, 3] (x, y, pressure) for the robot


class StrokeGAN:
    """G, D and their optimisers for one stroke type; ``write`` is the robot plus W(.)."""

    def __init__(self, write, hp: GanHyper | None = None, seed: int = 0):
        self.hp = hp or GanHyper()
        self.write = write
        torch.manual_seed(seed)
        self.gen = torch.Generator().manual_seed(seed + 1)
        self.G = StrokeGenerator(self.hp)
        self.D = StrokeDiscriminator(self.hp.d_hidden)
        # fused Adam: one kernel over G's 2.6 M parameters (about 5x the default on CPU)
        self.opt_g = torch.optim.Adam(self.G.parameters(), lr=self.hp.lr_g, fused=True)
        self.opt_d = torch.optim.Adam(self.D.parameters(), lr=self.hp.lr_d, betas=(0.5, 0.999), fused=True)

    def noise(self, n: int, gen: torch.Generator | None = None) -> torch.Tensor:
        """Z uniform in [-1, 1] (section III)."""
        return torch.rand(n, self.hp.Z, generator=gen or self.gen) * 2 - 1

    def _draw(self, z: torch.Tensor, gen: torch.Generator | None = None) -> tuple[Sample, torch.Tensor, torch.Tensor]:
        """Algorithm 1 lines 4-11: G's softmaxes (eqs. 2, 3) and a position and a width drawn
        from them for each point (inverse-CDF sampling with this learner's generator, or
        ``gen``: evaluation draws its own numbers and leaves training's stream alone)."""
        gen = gen or self.gen
        pos_logits, wid_logits = self.G(z)
        pos = sample_categorical(pos_logits.detach(), gen)
        wid = sample_categorical(wid_logits.detach(), gen)
        xy = positions_to_xy(pos)
        p = widths_to_pressure(wid, self.hp.R_N)
        traj = torch.cat([xy, p[..., None]], -1).numpy().astype(np.float32)
        return Sample(z, pos, wid, traj), pos_logits, wid_logits

    @torch.no_grad()
    def sample(self, n: int, z: torch.Tensor | None = None, gen: torch.Generator | None = None) -> Sample:
        """``n`` sampled strokes (noise drawn here unless given)."""
        return self._draw(self.noise(n, gen) if z is None else z, gen)[0]

    @staticmethod
    def _log_prob(s: Sample, pos_logits: torch.Tensor, wid_logits: torch.Tensor) -> torch.Tensor:
        lp = F.log_softmax(pos_logits, -1).gather(-1, s.positions[..., None]).squeeze(-1)
        lw = F.log_softmax(wid_logits, -1).gather(-1, s.widths[..., None]).squeeze(-1)
        return (lp + lw).sum(-1)

    def log_prob(self, s: Sample) -> torch.Tensor:
        """``log prod_i G(z)_i`` (eqs. 7, 9): log-probability of the sampled positions and widths."""
        return self._log_prob(s, *self.G(s.z))

    @staticmethod
    def _entropy(pos_logits: torch.Tensor, wid_logits: torch.Tensor) -> torch.Tensor:
        h = lambda lg: -(F.softmax(lg, -1) * F.log_softmax(lg, -1)).sum(-1)  # noqa: E731
        return (h(pos_logits) + h(wid_logits)).sum(-1)

    @torch.no_grad()
    def entropy(self, n: int = 256) -> float:
        """Mean entropy (nats) of G's softmaxes per stroke: how diverse its writing still is."""
        z = self.noise(n, torch.Generator().manual_seed(0))  # not the training stream
        return float(self._entropy(*self.G(z)).mean())

    def images(self, trajectory: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(self.write(trajectory), dtype=np.float32))

    @torch.no_grad()
    def reward(self, images: torch.Tensor) -> torch.Tensor:
        """D(W(G(z))) in (0, 1): the reward of a written stroke (section II-A)."""
        return torch.sigmoid(self.D(images))

    def g_step(self) -> dict:
        """One g-step (Algorithm 1 lines 4-13): sample, write, reward by D, eq. 10 update."""
        s, pos_logits, wid_logits = self._draw(self.noise(self.hp.batch))
        imgs = self.images(s.trajectory)
        r = self.reward(imgs)
        if self.hp.baseline == "none":
            adv = r
        elif self.hp.baseline == "mean":
            adv = r - r.mean()
        else:
            adv = (r - r.mean()) / (r.std() + 1e-6)
        loss = -(self._log_prob(s, pos_logits, wid_logits) * adv).mean()  # minus eq. 7 (eqs. 8-10)
        if self.hp.entropy_bonus:
            loss = loss - self.hp.entropy_bonus * self._entropy(pos_logits, wid_logits).mean()
        self.opt_g.zero_grad()
        loss.backward()
        self.opt_g.step()
        return {"reward": float(r.mean()), "g_loss": float(loss.detach())}

    def d_loss(self, real: torch.Tensor, fake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Eq. 6: ``-E[log D(x)] - E[log(1 - D(W(G(z))))]``, from logits (stable form)."""
        lr, lf = self.D(real), self.D(fake)
        loss = F.binary_cross_entropy_with_logits(lr, torch.ones_like(lr)) + \
            F.binary_cross_entropy_with_logits(lf, torch.zeros_like(lf))
        return loss, torch.sigmoid(lr).mean(), torch.sigmoid(lf).mean()

    def d_step(self, real: torch.Tensor) -> dict:
        """One d-step (Algorithm 1 lines 16-17): as many fresh fakes as real images, eq. 6."""
        fake = self.images(self.sample(len(real)).trajectory)
        loss, d_real, d_fake = self.d_loss(real, fake)
        self.opt_d.zero_grad()
        loss.backward()
        self.opt_d.step()
        return {"d_loss": float(loss.detach()), "d_real": float(d_real.detach()), "d_fake": float(d_fake.detach())}

    @torch.no_grad()
    def generate(self, n: int, gen: torch.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``n`` strokes from the current G: (trajectories ``[n, T_N, 3]``, images ``[n, 1, 28, 28]``)."""
        s = self.sample(n, gen=gen)
        return s.trajectory, self.images(s.trajectory).numpy()

"""The learner of paper 001: a GAN whose generator drives a writing robot (sections II-B to II-D).

* Generator G (section II-C): an MLP from noise ``Z`` (128-d, uniform in [-1, 1], section III)
  through ``128 * T_N`` hidden units to ``N_output = 784 T_N + R_N T_N`` outputs (eq. 1): for
  each of the ``T_N = 5`` trajectory points a softmax over the 784 pixel positions of the 28x28
  frame (eq. 2) and a softmax over ``R_N = 20`` width levels (eq. 3).
* Sampling: each point's position and width are drawn from their softmaxes (Algorithm 1,
  lines 6-11); position ``j`` is the centre of pixel ``(j // 28, j % 28)`` (with ``subpixel``
  S > 1, ours: the centre of one of the pixel's S x S cells, drawn from a third softmax per
  point, so that G can write between pixel centres) and width level
  ``i`` (0-based) presses the brush with pressure ``(i + 1) * 5 / R_N`` (eq. 11: the press depth
  ``tau`` comes from the sampled level).  The robot writes the five points in order, W(.) turns
  the board into a 28x28 image.
* Discriminator D (section II-B): an MLP 784-128-1 with a sigmoid output, trained by eq. 6.
* Policy gradient (eqs. 7-10): the reward of a stroke is D's output on its image; G ascends
  ``E[grad log prod_i G(z)_i * D(W(G(z)))]`` (eq. 9), where ``G(z)_i`` is the probability of the
  i-th point (its sampled position and its sampled width).  Eq. 7 is written as a loss without
  its sign; minimising it would *lower* the reward, so the loss here is its negative, as
  eqs. 8-10 (gradient ascent on J) intend.  ``baseline="none"`` is eq. 9 literally; the other
  baselines, the d-step and the levers against mode collapse (minibatch discrimination, the
  entropy reward, the start reward, the moving average of G) are
  :mod:`hitl.strokes.adversarial`'s, shared with paper 002.

The learner sees the robot only through ``write``: trajectories ``[B, T_N, 3]`` in, a
:class:`~sim.writer.WriteResult` out (any :class:`sim.writer.Writer`'s ``write``), whose images
``[B, 1, 28, 28]`` are what D sees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hitl.strokes.adversarial import AdversarialHyper, AdversarialLearner, Written, with_minibatch
from sim.seeding import torch_generator
from sim.trajectory import P_MAX


D_ARCHS = ("mlp", "cnn")


@dataclass
class GanHyper(AdversarialHyper):
    """Paper 001's sizes (sections II-B, II-C, III) and the optimiser settings (with ``batch``
    and ``baseline`` of :class:`~hitl.strokes.adversarial.AdversarialHyper`)."""

    Z: int = 128  # noise dimension (section II-C)
    T_N: int = 5  # trajectory points (section II-C)
    R_N: int = 20  # width levels (eq. 1)
    K: int = 784  # pixel positions of the 28x28 frame (eq. 2)
    d_hidden: int = 128  # D: 784-128-1 (section II-B)
    lr_g: float = 5e-4  # Adam (section II-D names Adam and RMSprop)
    lr_d: float = 2e-4
    entropy_bonus: float = 0.0  # weight of the policy's softmax entropy given z in the loss; 0 = the paper
    d_arch: str = "mlp"  # D: "mlp" (784-128-1, section II-B) or "cnn" (paper 002's Figure 4 network)
    subpixel: int = 1  # cells per pixel side each point also picks one of (a softmax over S^2; ours);
    #                    1 = eq. 2's pixel centres

    def __post_init__(self):
        super().__post_init__()
        self.check_positive("Z", "T_N", "R_N", "d_hidden", "subpixel")
        if self.d_arch not in D_ARCHS:
            raise ValueError(f"d_arch must be one of {', '.join(D_ARCHS)}; got {self.d_arch!r}")
        if self.K != 784:
            raise ValueError("K is the 784 pixel positions of the 28x28 frame (eq. 2)")


class StrokeGenerator(nn.Module):
    """G: z (Z) -> 128 T_N hidden -> logits of T_N position softmaxes (784) and width softmaxes
    (R_N), eq. 1; with ``subpixel`` S > 1 also T_N softmaxes over a pixel's S^2 cells (ours).
    ``forward`` returns the heads in that order: ``(position, width)`` or ``(position, width,
    cell)``, each ``[B, T_N, size]``."""

    def __init__(self, hp: GanHyper):
        super().__init__()
        self.hp = hp
        self.sizes = (hp.K, hp.R_N) + ((hp.subpixel ** 2,) if hp.subpixel > 1 else ())
        self.hidden = nn.Linear(hp.Z, 128 * hp.T_N)
        self.out = nn.Linear(128 * hp.T_N, sum(self.sizes) * hp.T_N)  # eq. 1 (+ T_N S^2 cells)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, ...]:
        o = self.out(F.relu(self.hidden(z)))
        t, heads, at = self.hp.T_N, [], 0
        for size in self.sizes:  # eq. 2's position logits, eq. 3's width logits (, the cells')
            heads.append(o[:, at:at + size * t].view(-1, t, size))
            at += size * t
        return tuple(heads)


class StrokeDiscriminator(nn.Module):
    """D: MLP 784-128-1 (section II-B); returns the logit, ``sigmoid`` of it is D(x).  With
    ``minibatch_kernels`` the hidden layer's 128 features are joined by minibatch
    discrimination's (:class:`~hitl.strokes.adversarial.MinibatchDiscrimination`)."""

    def __init__(self, hidden: int = 128, minibatch_kernels: int = 0, minibatch_dims: int = 5):
        super().__init__()
        self.fc1 = nn.Linear(784, hidden)
        self.minibatch, width = with_minibatch(hidden, minibatch_kernels, minibatch_dims)
        self.fc2 = nn.Linear(width, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.minibatch(F.leaky_relu(self.fc1(x.flatten(1)), 0.2))).squeeze(-1)


def positions_to_xy(idx: torch.Tensor, cell: torch.Tensor | None = None, subpixel: int = 1) -> torch.Tensor:
    """Pixel index j of the 28x28 frame -> paper units (x, y) of its centre; with ``subpixel``
    S > 1, of the centre of its cell ``cell`` (row-major in the pixel's S x S cells)."""
    if cell is None or subpixel == 1:
        return torch.stack([(idx % 28).float() + 0.5, (idx // 28).float() + 0.5], -1)
    return torch.stack([(idx % 28).float() + ((cell % subpixel).float() + 0.5) / subpixel,
                        (idx // 28).float() + ((cell // subpixel).float() + 0.5) / subpixel], -1)


def widths_to_pressure(level: torch.Tensor, r_n: int) -> torch.Tensor:
    """Width level i in 0..R_N-1 -> brush pressure (i + 1) P_MAX / R_N (eq. 11's tau)."""
    return (level.float() + 1.0) * (P_MAX / r_n)


def nearest_trajectory(trajectory: np.ndarray, r_n: int, subpixel: int = 1) -> np.ndarray:
    """The trajectory ``[..., 3]`` G can write nearest to ``trajectory``: each point moved to the
    centre of its pixel (eq. 2's 784 positions; with ``subpixel`` S, of its pixel's S x S cell)
    and its pressure to the nearest of the ``R_N`` width levels (eq. 3)."""
    t = np.asarray(trajectory, np.float32).copy()
    t[..., :2] = (np.clip(np.floor(t[..., :2] * subpixel), 0, 28 * subpixel - 1) + 0.5) / subpixel
    level = np.clip(np.round(t[..., 2] * r_n / P_MAX) - 1, 0, r_n - 1)
    t[..., 2] = (level + 1) * (P_MAX / r_n)
    return t


def sample_categorical(logits: torch.Tensor, gen: torch.Generator, temperature: float = 1.0) -> torch.Tensor:
    """One draw from each softmax ``[..., K]`` by inverse CDF (much faster than multinomial), of
    ``softmax(logits / temperature)``: 1 is the softmax itself (eqs. 2, 3), lower sharpens it,
    0 takes its mode (the draw still uses one number per softmax, so streams stay aligned)."""
    if temperature != 1.0:
        logits = logits / temperature if temperature > 0 else torch.where(
            logits == logits.amax(-1, keepdim=True), 0.0, -math.inf)
    c = F.softmax(logits, -1).cumsum(-1)
    u = torch.rand(c.shape[:-1] + (1,), generator=gen, dtype=c.dtype) * c[..., -1:]
    return torch.searchsorted(c, u).squeeze(-1).clamp_max(logits.shape[-1] - 1)


@dataclass
class Sample:
    z: torch.Tensor  # [B, Z]
    positions: torch.Tensor  # [B, T_N] pixel indices
    widths: torch.Tensor  # [B, T_N] width levels
    trajectory: np.ndarray | None  # [B, T_N, 3] (x, y, pressure) for the robot
    cells: torch.Tensor | None = None  # [B, T_N] sub-pixel cells (subpixel > 1)

    @property
    def actions(self) -> tuple[torch.Tensor, ...]:
        """The choices in the order of G's heads: positions, widths (, cells)."""
        return (self.positions, self.widths) + (() if self.cells is None else (self.cells,))


class StrokeGAN(AdversarialLearner):
    """G, D and their optimisers for one stroke type; ``write`` is the robot plus W(.)."""

    def __init__(self, write, hp: GanHyper | None = None, seed: int = 0, human_start=None):
        hp = hp or GanHyper()
        # fused Adam: one kernel over G's 2.6 M parameters (about 5x the default on CPU)
        if hp.d_arch == "cnn":  # ours, an option: the convolutional D of paper 002 (Figure 4)
            from hitl.strokes.lstm import CnnDiscriminator
            make_d = CnnDiscriminator
        else:
            make_d = lambda kernels, dims: StrokeDiscriminator(hp.d_hidden, kernels, dims)  # noqa: E731
        super().__init__(write, hp, seed, lambda: StrokeGenerator(hp), make_d, fused=True, human_start=human_start)

    def noise(self, n: int, gen: torch.Generator | None = None) -> torch.Tensor:
        """Z uniform in [-1, 1] (section III)."""
        return torch.rand(n, self.hp.Z, generator=gen or self.gen) * 2 - 1

    def _draw(self, z: torch.Tensor, gen: torch.Generator | None = None, net: nn.Module | None = None,
              temperature: float = 1.0) -> tuple[Sample, tuple[torch.Tensor, ...]]:
        """Algorithm 1 lines 4-11: G's softmaxes (eqs. 2, 3) and a position and a width drawn
        from them for each point (inverse-CDF sampling with this learner's generator, or
        ``gen``: evaluation draws its own numbers and leaves training's stream alone), then,
        with ``subpixel`` > 1, a cell of each point's pixel.  ``net``: another generator of the
        same shape (G's moving average); ``temperature``: the softmaxes' (:func:`sample_categorical`;
        training samples at 1, the paper's).  Returns the sample and G's logits (its heads)."""
        gen = gen or self.gen
        logits = (net or self.G)(z)
        pos, wid, *cell = [sample_categorical(lg.detach(), gen, temperature) for lg in logits]
        cell = cell[0] if cell else None
        xy = positions_to_xy(pos, cell, self.hp.subpixel)
        p = widths_to_pressure(wid, self.hp.R_N)
        traj = torch.cat([xy, p[..., None]], -1).numpy().astype(np.float32)
        return Sample(z, pos, wid, traj, cell), logits

    @torch.no_grad()
    def sample(self, n: int, z: torch.Tensor | None = None, gen: torch.Generator | None = None,
               net: nn.Module | None = None, temperature: float = 1.0) -> Sample:
        """``n`` sampled strokes (noise drawn here unless given)."""
        return self._draw(self.noise(n, gen) if z is None else z, gen, net, temperature)[0]

    @staticmethod
    def _log_prob(actions: tuple[torch.Tensor, ...], logits: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return sum(F.log_softmax(lg, -1).gather(-1, a[..., None]).squeeze(-1)
                   for lg, a in zip(logits, actions)).sum(-1)

    def log_prob(self, s: Sample) -> torch.Tensor:
        """``log prod_i G(z)_i`` (eqs. 7, 9): log-probability of the sampled positions and widths
        (and cells)."""
        return self._log_prob(s.actions, self.G(s.z))

    @staticmethod
    def _entropy(logits: tuple[torch.Tensor, ...]) -> torch.Tensor:
        h = lambda lg: -(F.softmax(lg, -1) * F.log_softmax(lg, -1)).sum(-1)  # noqa: E731
        return sum(h(lg) for lg in logits).sum(-1)

    @torch.no_grad()
    def entropy_given_z(self, n: int = 256, net: nn.Module | None = None) -> float:
        """Mean entropy (nats per stroke) of G's softmaxes for a *fixed* noise z: how random the
        sampling of one z's points still is (48.3 when uniform).  It says nothing of how the
        strokes differ across z: a G that writes one stroke for every z, but samples it
        loosely, scores high (variety across z is the studies' ``variety``)."""
        z = self.noise(n, torch_generator("entropy probe"))  # the same noise always, not the training stream
        return float(self._entropy((net or self.G)(z)).mean())

    def write_strokes(self, trajectory: np.ndarray) -> Written:
        """The robot writes ``trajectory`` ``[B, T_N, 3]``; its W(.) images and traced tip paths."""
        res = self.write(trajectory)
        return Written(trajectory, np.asarray(res.images, dtype=np.float32), res.tip_paths)

    @property
    def n_points(self) -> int:
        """Points per stroke, T_N."""
        return self.hp.T_N

    def demonstration_data(self, demos: np.ndarray) -> tuple[torch.Tensor, ...]:
        """The demonstrations as G's choices, in the order of its heads: each point's pixel
        position and width level (and cell of its pixel) (:func:`nearest_trajectory`)."""
        if demos.shape[1] != self.hp.T_N:
            raise ValueError(f"demonstrations have {demos.shape[1]} points; this G writes T_N={self.hp.T_N}")
        s = self.hp.subpixel
        t = nearest_trajectory(demos, self.hp.R_N, s)
        fine = np.floor(t[..., :2] * s).astype(np.int64)  # [..., (x, y)] on the 28 S grid
        pos = (fine[..., 1] // s) * 28 + fine[..., 0] // s
        level = np.round(t[..., 2] * self.hp.R_N / P_MAX).astype(np.int64) - 1
        cell = (fine[..., 1] % s) * s + fine[..., 0] % s
        return tuple(torch.as_tensor(a) for a in (pos, level) + ((cell,) if s > 1 else ()))

    def demonstration_log_prob(self, data, idx: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Eq. 7's log-probability of the demonstrated positions and widths given the noise z
        (G's points are independent given z: with one z per demonstration, maximum likelihood
        fits each point's marginal; the best of several z lets z carry the stroke's shape)."""
        return self._log_prob(tuple(a[idx] for a in data), self.G(noise))

    def demonstration_log_prob_table(self, data, idx: torch.Tensor, pool: torch.Tensor) -> torch.Tensor:
        """Eq. 7's log-probability of every demonstration ``idx`` under every noise draw of
        ``pool``, ``[P, n]``: G's softmaxes for the pool once (points independent given z), then
        each demonstration's positions and widths looked up in them."""
        point = torch.arange(self.hp.T_N)[None, :]  # [1, T_N] against the demonstrations' [n, T_N]
        return sum(F.log_softmax(lg.float(), -1)[:, point, a[idx]] for lg, a in zip(self.G(pool), data)).sum(-1)

    def g_step(self) -> dict:
        """One g-step (Algorithm 1 lines 4-13): sample, write, reward by D(W(G(z))), eq. 10 update."""
        s, logits = self._draw(self.noise(self.hp.batch))
        r, r_d = self.rewards(self.write_strokes(s.trajectory))
        loss = self.reinforce_loss(r, self._log_prob(s.actions, logits))  # minus eq. 7 (eqs. 8-10)
        if self.hp.entropy_bonus:  # the policy's entropy given z (the RL entropy bonus)
            loss = loss - self.hp.entropy_bonus * self._entropy(logits).mean()
        if self.hp.kl_to_start:  # KL control towards the G Algorithm 1 started from (the cloned G)
            with torch.no_grad():
                start = self.start_policy()(s.z)
            loss = loss + self.hp.kl_to_start * self.policy_kl(logits, start).mean()
        return self.ascend(loss, r_d)

    @staticmethod
    def policy_kl(logits, reference) -> torch.Tensor:
        """``[B]``: ``KL(G(z) || G_ref(z))`` in nats, summed over the points' position and width
        (and cell) softmaxes (eqs. 2, 3; the points and their factors are independent given z, so
        their KLs add), from the heads' logits of both."""
        kl = lambda p, q: (F.softmax(p, -1) * (F.log_softmax(p, -1) - F.log_softmax(q, -1))).sum(-1)  # noqa: E731
        return sum(kl(p, q) for p, q in zip(logits, reference)).sum(-1)

    def fakes(self, n: int) -> torch.Tensor:
        """The d-step's fakes (Algorithm 1 lines 16-17, eq. 6): ``n`` fresh strokes."""
        return torch.as_tensor(self.write_strokes(self.sample(n).trajectory).images)

    @torch.no_grad()
    def generate(self, n: int, gen: torch.Generator | None = None, net: nn.Module | None = None,
                 temperature: float = 1.0) -> Written:
        """``n`` strokes from ``net`` (default the current G): trajectories ``[n, T_N, 3]``, images
        ``[n, 1, 28, 28]`` and tip paths."""
        return self.write_strokes(self.sample(n, gen=gen, net=net, temperature=temperature).trajectory)

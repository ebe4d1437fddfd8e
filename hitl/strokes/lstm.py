"""The learner of paper 002: an LSTM that writes one point per loop, looking at the board.

Generation module (section 2.2, Figure 2, eqs. 1-4, 9, 10, 16):

* the LSTM has one hidden layer of 60 units; its input at loop ``i`` is the 28x28 image
  ``p_{i-1}`` of what the robot has written so far (``p_0`` blank), eq. 1
  ``h_i, c_i = LSTM(p_{i-1}, h_{i-1}, c_{i-1})``;
* ``h_0`` comes from the mean image of the stroke type's real samples (eq. 16) and ``c_0`` from a
  random 28x28 vector (the source of style variety); both are 784-d in the paper while the
  LSTM's state is 60-d, so each passes through a learned linear map to 60 (then ``tanh`` for
  ``h_0``, which lies in (-1, 1) like every LSTM output);
* ``mu_i = sigmoid(f(h_i))`` with ``f`` two fully connected layers (eq. 2);
* the point is drawn from a Gaussian around ``t * mu_i``, ``t = (28, 28, 4)`` (eqs. 3, 4).  Eq. 4
  reads ``M_i ~ t x N(x | mu, E)``, i.e. an identity covariance in the unit box, a standard
  deviation of 28 paper units, which would scatter every point across the whole frame; we read
  it as the mean scaled by ``t`` with the identity covariance in paper units (as paper 000's
  ``Sigma = I``), ``M_i ~ N(t * mu_i, diag(sigma, sigma, sigma_z)^2)``, ``sigma = sigma_z = 1``
  by default.  ``sigma_z = sigma * t_z / 28`` reads eq. 4's ``t x`` as scaling the noise of every
  coordinate alike (the press then jitters by the same fraction of its range as the position,
  not by a quarter of it).  Raw samples are clipped by the writer (DESIGN decision 1); the
  log-likelihood is that of the raw sample.
* the robot writes ``M_0`` (a dot) at the first loop and the segment ``M_{i-1} -> M_i`` at each
  later one (eq. 9); the camera's image of the board is the next loop's input.  Here the robot
  is any writer (``write(points) -> WriteResult``) and the camera a
  :class:`sim.strokes.loop_camera.LoopCamera`; the final image is the writer's W(.) output, ``p_k`` (eq. 10).

Discriminator (section 2.3, Figure 4): two convolutional layers to 320 features, two fully
connected layers to one output (the PyTorch MNIST network the figure shows).

Training (section 2.4, Algorithm 1): eqs. 11-12 print ``sigmoid`` where the GAN objective has
``log`` (``E[sigmoid(D(x))] + E[sigmoid(1 - D(G))]`` is not a GAN loss and has no ``log``); we
implement the intended eq. 12, ``D_loss = -E[log D(x)] - E[log(1 - D(G(p_0, h_0, c_0)))]`` with
``D = sigmoid(logit)`` (paper 001 eq. 6).  Eqs. 13-14 print a *product* of log-probabilities but
describe "the occurrence probability of the stroke calculated by multiplying the likelihood
probabilities of all the trajectory points", whose log is the *sum* of the points'
log-likelihoods; we implement the sum.  As in paper 001, eq. 13 is written without the sign
that gradient *ascent* (eq. 15) needs; the loss here is its negative.  The baselines, the reward
and the d-step are :mod:`hitl.strokes.adversarial`'s, shared with paper 001, with the levers
against mode collapse and the start reward.

Ours, not in the paper: ``step_noise`` (0 = the paper) appends that many fresh standard normal
numbers to the LSTM's input at every loop, noise injected per step, a source of variety beside
``c_0`` that the LSTM cannot learn to map away once and for all (``c_0`` passes through a learned
map, which training can shrink).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hitl.strokes.adversarial import AdversarialHyper, AdversarialLearner, Written, with_minibatch
from sim.classifier import max_pool_2x2
from sim.strokes.loop_camera import LoopCamera


@dataclass
class LstmHyper(AdversarialHyper):
    """Paper 002's sizes (section 2.2) and the optimiser settings (with ``batch`` and
    ``baseline`` of :class:`~hitl.strokes.adversarial.AdversarialHyper`)."""

    hidden: int = 60  # LSTM hidden units (section 2.2)
    fc_hidden: int = 64  # width of f's first layer (eq. 2: "two-layer full connection")
    t: tuple[float, float, float] = (28.0, 28.0, 4.0)  # eq. 4: the maximum of (x, y, z)
    sigma: float = 1.0  # std of x and y of the Gaussian in paper units (eq. 3, see module docstring)
    sigma_z: float = 1.0  # std of the press z (pressure units)
    step_noise: int = 0  # fresh noise numbers appended to the input at each loop; 0 = the paper
    lr_g: float = 3e-4
    lr_d: float = 1e-4

    def __post_init__(self):
        super().__post_init__()
        if self.sigma <= 0 or self.sigma_z <= 0:
            raise ValueError(f"sigma and sigma_z must be positive; got {self.sigma}, {self.sigma_z}")
        if self.step_noise < 0:
            raise ValueError(f"step_noise must be >= 0; got {self.step_noise}")
        self.check_positive("hidden", "fc_hidden")
        if self.imitation_pool:  # each (noise, stroke) pair's likelihood is a run of the LSTM over the stroke's frames
            raise ValueError("imitation_pool is the GAN's (its points are independent given z, so one pass over a pool "
                             "scores every demonstration); the LSTM takes imitation_samples draws per demonstration")


class LstmGenerator(nn.Module):
    """Eqs. 1, 2 and 16: ``(h_0, c_0)`` from the mean image and noise, then one step per loop."""

    def __init__(self, hp: LstmHyper):
        super().__init__()
        self.hp = hp
        self.h_from_mean = nn.Linear(784, hp.hidden)  # eq. 16's h_0, mapped to 60-d
        self.c_from_noise = nn.Linear(784, hp.hidden)  # c_0 "a random vector of 28 x 28"
        self.cell = nn.LSTMCell(784 + hp.step_noise, hp.hidden)  # eq. 1 (its input p_{i-1}, and step noise)
        self.f = nn.Sequential(nn.Linear(hp.hidden, hp.fc_hidden), nn.ReLU(), nn.Linear(hp.fc_hidden, 3))
        self.register_buffer("t", torch.tensor(hp.t, dtype=torch.float32))

    def initial_state(self, mean_image: torch.Tensor, noise: torch.Tensor):
        b = noise.shape[0]
        h0 = torch.tanh(self.h_from_mean(mean_image.reshape(1, 784))).expand(b, -1)
        c0 = self.c_from_noise(noise.reshape(b, 784))
        return h0, c0

    def step(self, p_prev: torch.Tensor, h: torch.Tensor, c: torch.Tensor, eps: torch.Tensor | None = None):
        """One loop: eq. 1 then eq. 2; returns the mean ``t * mu_i`` in paper units and the state.
        ``eps``: the loop's step noise ``[B, step_noise]`` (when ``step_noise > 0``)."""
        x = p_prev.reshape(p_prev.shape[0], 784)
        h, c = self.cell(x if eps is None else torch.cat([x, eps], 1), (h, c))
        mu = torch.sigmoid(self.f(h))  # eq. 2
        return mu * self.t, h, c


class CnnDiscriminator(nn.Module):
    """Figure 4: conv(10, 5x5) - pool - conv(20, 5x5) - pool -> 320 -> fc(50) -> fc(1) (a logit).
    With ``minibatch_kernels`` fc(50)'s features are joined by minibatch discrimination's
    (:class:`~hitl.strokes.adversarial.MinibatchDiscrimination`)."""

    def __init__(self, minibatch_kernels: int = 0, minibatch_dims: int = 5):
        super().__init__()
        self.conv1 = nn.Conv2d(1, 10, 5)
        self.conv2 = nn.Conv2d(10, 20, 5)
        self.fc1 = nn.Linear(320, 50)
        self.minibatch, width = with_minibatch(50, minibatch_kernels, minibatch_dims)
        self.fc2 = nn.Linear(width, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(max_pool_2x2(self.conv1(x)))
        x = F.relu(max_pool_2x2(self.conv2(x)))
        return self.fc2(self.minibatch(F.relu(self.fc1(x.flatten(1))))).squeeze(-1)


@dataclass
class Rollout(Written):
    """One closed-loop generation of ``B`` strokes with ``k`` loops each: ``points`` ``[B, k, 3]``
    are the raw samples M_i (paper units, before the writer's clipping), ``images`` W(.) of the
    whole stroke (the discriminator's input)."""

    inputs: np.ndarray  # [B, k, 1, 28, 28] the LSTM's input at each loop: p_0 (blank) .. p_{k-1}
    frames: np.ndarray  # [B, k, 1, 28, 28] the loop camera's image after each loop: p_1 .. p_k
    log_prob: torch.Tensor  # [B] sum over loops of log N(M_i | t mu_i, diag(std)^2) (eq. 13)
    step_noise: np.ndarray  # [B, k, step_noise] the noise appended to each loop's input (may be empty)
    noise: torch.Tensor  # [B, 784] c_0's random vector
    means: torch.Tensor  # [B, k, 3] t * mu_i of each loop (with its graph under ``grad``)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, sigma) -> torch.Tensor:
    """Eq. 3 with the diagonal covariance ``diag(sigma)^2`` (``sigma`` a number or one per
    coordinate): log-density of ``x`` summed over its last axis."""
    s = torch.as_tensor(sigma, dtype=x.dtype).expand(x.shape[-1])
    return (-0.5 * ((x - mean) / s) ** 2 - torch.log(s) - 0.5 * math.log(2 * math.pi)).sum(-1)


class StrokeLSTMGAN(AdversarialLearner):
    """LSTM generator, CNN discriminator and their optimisers for one stroke type.

    ``write(points [B, n, 3]) -> WriteResult`` is the robot (any number of points ``n``);
    ``camera`` the loop camera; ``mean_image`` the type's mean real image (eq. 16); ``k`` the
    number of loops (2 for simple strokes, 5 for complex ones, section 2.2); ``human_start`` the
    type's mean human start point (for the start reward)."""

    def __init__(self, write, mean_image, k: int, hp: LstmHyper | None = None,
                 camera: LoopCamera | None = None, seed: int = 0, human_start=None):
        if k < 1:
            raise ValueError(f"the number of loops k must be at least 1; got {k}")
        hp = hp or LstmHyper()
        self.k = k
        self.camera = camera or LoopCamera()
        self.mean_image = torch.as_tensor(np.asarray(mean_image, np.float32)).reshape(784)
        self.std = torch.tensor([hp.sigma, hp.sigma, hp.sigma_z])  # of (x, y, z), eq. 3
        super().__init__(write, hp, seed, lambda: LstmGenerator(hp), CnnDiscriminator, human_start=human_start)

    def noise(self, n: int, gen: torch.Generator | None = None) -> torch.Tensor:
        """c_0's random 28x28 vector, standard normal."""
        return torch.randn(n, 784, generator=gen or self.gen)

    def rollout(self, n: int, noise: torch.Tensor | None = None, grad: bool = False,
                deterministic: bool = False, gen: torch.Generator | None = None,
                net: nn.Module | None = None, temperature: float = 1.0) -> Rollout:
        """Algorithm 1 lines 4-8: ``k`` loops of LSTM step, Gaussian sample, robot writes,
        camera looks.  With ``grad`` the log-likelihood keeps its graph for eq. 14;
        ``deterministic`` writes the means (no sampling); ``gen`` draws the random numbers
        (default: the learner's own stream); ``net`` another generator of the same shape
        (G's moving average); ``temperature`` scales the Gaussian's standard deviations (eq. 3;
        training samples at 1, the paper's; 0 writes the means, drawing the same numbers)."""
        gen = gen or self.gen
        G = net or self.G
        noise = self.noise(n, gen) if noise is None else noise
        with torch.set_grad_enabled(grad):
            h, c = G.initial_state(self.mean_image, noise)
            p = torch.zeros(n, 1, 28, 28)  # p_0: a blank image
            points, inputs, frames, logp, eps_all, means = [], [], [], [], [], []
            res = None
            for _i in range(self.k):
                inputs.append(p.numpy())
                eps = torch.randn(n, self.hp.step_noise, generator=gen) if self.hp.step_noise else None
                eps_all.append(np.zeros((n, 0), np.float32) if eps is None else eps.numpy())
                mean, h, c = G.step(p, h, c, eps)
                means.append(mean)
                m = mean.detach().clone()
                if not deterministic:
                    m = m + (temperature * self.std) * torch.randn(m.shape, generator=gen)  # 1.0 * std is std
                logp.append(gaussian_log_prob(m, mean, self.std))
                points.append(m.numpy())
                res = self.write(np.stack(points, 1))  # eq. 9: M_0, or M_{i-1} -> M_i added
                frame = self.camera(res.tip_paths)
                frames.append(frame)
                p = torch.as_tensor(frame)
            log_prob = torch.stack(logp, 1).sum(1)
        return Rollout(points=np.stack(points, 1).astype(np.float32), images=np.asarray(res.images, np.float32),
                       tip_paths=res.tip_paths, inputs=np.stack(inputs, 1), frames=np.stack(frames, 1),
                       log_prob=log_prob, step_noise=np.stack(eps_all, 1), noise=noise, means=torch.stack(means, 1))

    @property
    def n_points(self) -> int:
        """Points per stroke: one per loop."""
        return self.k

    @torch.no_grad()
    def demonstration_data(self, demos: np.ndarray):
        """The demonstrations' points and the LSTM's input at each loop had it written them
        (teacher forcing): ``p_0`` blank, then the loop camera's image of the first ``i`` points."""
        if demos.shape[1] != self.k:
            raise ValueError(f"demonstrations have {demos.shape[1]} points; this LSTM writes k={self.k}")
        inputs = [np.zeros((len(demos), 1, 28, 28), np.float32)]
        for i in range(1, self.k):
            inputs.append(np.asarray(self.camera(self.write(demos[:, :i]).tip_paths), np.float32))
        return torch.as_tensor(demos), torch.as_tensor(np.stack(inputs, 1))

    def demonstration_log_prob(self, data, idx: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Eq. 13's log-likelihood of the demonstrations ``idx`` given ``c_0``'s ``noise``,
        teacher-forced (each loop sees the demonstration written so far)."""
        points, inputs = data[0][idx], data[1][idx]
        n = len(idx)
        means = self.teacher_forced_means(self.G, inputs, noise, lambda i: torch.randn(
            n, self.hp.step_noise, generator=self.gen) if self.hp.step_noise else None)
        return sum((gaussian_log_prob(points[:, i], means[:, i], self.std) for i in range(self.k)), 0.0)

    def teacher_forced_means(self, net: nn.Module, inputs: torch.Tensor, noise: torch.Tensor, step_noise):
        """``[B, k, 3]``: ``net``'s means ``t * mu_i`` at each loop, each loop reading the given
        ``inputs[:, i]`` (teacher forcing) from ``c_0``'s ``noise``; ``step_noise(i)`` the loop's
        step noise (or None)."""
        h, c = net.initial_state(self.mean_image, noise)
        means = []
        for i in range(self.k):
            mean, h, c = net.step(inputs[:, i], h, c, step_noise(i))
            means.append(mean)
        return torch.stack(means, 1)

    select_in_bfloat16 = False  # its M x batch rows are cheap (hidden 60); its search stays float32

    @property
    def reselectable(self) -> bool:
        """Step noise is drawn inside :meth:`demonstration_log_prob`: with it, best of many keeps
        every draw's graph (its likelihood cannot be taken again with the same step noise)."""
        return not self.hp.step_noise

    def g_step(self) -> dict:
        """One g-step: a batch of closed-loop rollouts, rewards D(G(p_0, h_0, c_0)), eq. 15 update."""
        r = self.rollout(self.hp.batch, grad=True)
        total, r_d = self.rewards(r)
        loss = self.reinforce_loss(total, r.log_prob)  # minus eq. 13 (ascent, eqs. 14-15)
        if self.hp.kl_to_start:  # KL control towards the LSTM Algorithm 1 started from (the cloned one)
            loss = loss + self.hp.kl_to_start * self.policy_kl(r).mean()
        return self.ascend(loss, r_d)

    def policy_kl(self, r: Rollout) -> torch.Tensor:
        """``[B]``: ``KL(G || G_0)`` in nats along the rollout ``r``: at each loop the two Gaussians
        (eq. 3, the same ``diag(std)^2``) given the same board so far, the same ``c_0`` noise and
        step noise, ``sum |t mu - t mu_0|^2 / (2 std^2)``, summed over the loops.  G_0 (the cloned
        LSTM, frozen) is teacher-forced on the frames G wrote; the states are G's, so the gradient
        flows through G's means only (the per-state KL penalty of RL fine-tuning)."""
        with torch.no_grad():
            ref = self.teacher_forced_means(self.start_policy(), torch.as_tensor(r.inputs), r.noise, lambda i: (
                torch.as_tensor(r.step_noise[:, i]) if self.hp.step_noise else None))
        return (((r.means - ref) / self.std) ** 2 / 2).sum((1, 2))

    def fakes(self, n: int) -> torch.Tensor:
        """The d-step's fakes (Algorithm 1 lines 12-13, eq. 12 as intended): ``n`` fresh strokes."""
        return torch.as_tensor(self.rollout(n).images)

    @torch.no_grad()
    def generate(self, n: int, gen: torch.Generator | None = None, net: nn.Module | None = None,
                 temperature: float = 1.0) -> Rollout:
        """``n`` strokes from ``net`` (default the current LSTM; ``gen``: evaluation's own random
        numbers) at the sampling ``temperature`` (:meth:`rollout`)."""
        return self.rollout(n, gen=gen, net=net, temperature=temperature)

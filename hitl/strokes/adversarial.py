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

Ours, not in the papers, each off by default in :class:`AdversarialHyper` (the studies decide
their own defaults from measurements, see docs/strokes.md):

* ``minibatch_kernels``: minibatch discrimination in D (Salimans et al. 2016, section 3.2,
  :class:`MinibatchDiscrimination`): D sees how close each stroke is to the others of its batch,
  so a batch of near copies is told from a batch of real strokes, and each copy's reward drops;
* ``diversity``: the numeral learner's entropy reward (``hitl.losses.knn_entropy_reward``, a
  k-nearest-neighbour estimate of the entropy of the batch's writing) added to D's;
* ``direction``: a reward for landing the brush at the end where people start the stroke
  (:func:`start_reward`), which D, seeing only the finished image, cannot give;
* ``ema``: an exponential moving average of G's weights (Yazici et al. 2019), an evaluation-time
  generator that does not take part in training;
* ``kl_to_start``: a penalty on the divergence of G's policy from the G that Algorithm 1
  started from (the cloned G after :meth:`AdversarialLearner.imitate`), ``KL(G(z) || G_0(z))``
  in every g-step's loss: the KL control of RL fine-tuning from a pretrained policy (Jaques et
  al. 2017, Ziegler et al. 2019).  While D is still at chance its rewards are noise, and Adam
  turns that noise into full-size steps that walk G off its cloned strokes; the penalty holds
  G's policy near the cloned one unless D's reward pays for leaving it (the GAN: its softmaxes
  given z; the LSTM: its Gaussians along the boards it wrote, the cloned LSTM teacher-forced on
  them);
* :meth:`AdversarialLearner.imitate`: behaviour cloning before Algorithm 1, maximum likelihood
  of demonstrations (the real training strokes resampled to the learner's points) under G's
  policy, the pre-training of SeqGAN (Yu et al. 2017) and of GAIL with BC (Jena et al. 2020);
  the adversarial steps then start from a G that already writes the type; ``imitation_weight``
  keeps that likelihood in every g-step's loss (the behaviour-cloning term of DAPG, Rajeswaran
  et al. 2018, and of GAIL with BC), so the adversarial reward corrects G without walking it away
  from the demonstrations.

With any of the extra rewards, D's reward and each extra reward are standardised within the
batch and summed with their weights (as the numeral learner mixes its rewards); the baseline
then applies to the sum.

A learner subclasses :class:`AdversarialLearner` and supplies G, D, ``g_step`` (its rollout,
then :meth:`~AdversarialLearner.rewards`, :meth:`~AdversarialLearner.reinforce_loss` and
:meth:`~AdversarialLearner.ascend`), ``fakes`` (images of fresh strokes for the d-step) and
``generate`` (a :class:`Written` batch from G or its average).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hitl.losses import knn_entropy_reward
from sim.seeding import torch_generator
from sim.strokes.dataset import normalise_centreline
from sim.trajectory import clip_to_bounds

def _native_bfloat16() -> bool:
    """Whether this CPU does bfloat16 matrix products natively (oneDNN's check: AVX-512 BF16 or AMX)."""
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch build without the check: stay in float32
        return False


NATIVE_BFLOAT16 = _native_bfloat16()

BASELINES = ("none", "mean", "normalised")
IMITATION_SCHEDULES = ("constant", "cosine")


def imitation_lr_factor(schedule: str, step: int, steps: int) -> float:
    """The cloning learning rate's factor at ``step`` of ``steps``: 1 throughout (``"constant"``)
    or cosine annealing without restarts (Loshchilov and Hutter 2017, eq. 5 with eta_min = 0 and
    one period of ``steps``): ``(1 + cos(pi step / steps)) / 2``, 1 at the first step."""
    if schedule == "constant":
        return 1.0
    if schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * step / steps))
    raise ValueError(f"schedule must be one of {', '.join(IMITATION_SCHEDULES)}; got {schedule!r}")


@dataclass
class AdversarialHyper:
    """What both learners' settings hold: the batch, the baseline and the levers against mode
    collapse (subclasses add their paper's sizes and learning rates ``lr_g``, ``lr_d``).  Every
    lever's default is the papers' algorithm."""

    batch: int = 64  # strokes per g-step; fake images per d-step equal the real ones
    baseline: str = "normalised"
    minibatch_kernels: int = 0  # B of minibatch discrimination in D; 0 = the papers' D
    minibatch_dims: int = 5  # C, the dimension of each kernel's projection
    diversity: float = 0.0  # beta of the kNN entropy reward; 0 = D's reward only
    diversity_k: int = 3  # its k-th nearest neighbour
    direction: float = 0.0  # weight of the start reward; 0 = D's reward only
    ema: float = 0.0  # decay of the moving average of G's weights; 0 = no average
    imitation_weight: float = 0.0  # weight of the demonstrations' likelihood in each g-step; 0 = REINFORCE only
    imitation_samples: int = 1  # noise draws per demonstration, the best one's likelihood counts; 1 = plain MLE
    imitation_pool: int = 0  # noise draws shared by a batch's demonstrations, each takes its best;
    #                          0 = imitation_samples each
    imitation_reverse: float = 0.0  # with a pool: weight of each draw's likelihood of its best demonstration; 0 = none
    kl_to_start: float = 0.0  # weight of KL(G || the G Algorithm 1 started from) in each g-step's loss; 0 = none

    def __post_init__(self):
        if self.baseline not in BASELINES:
            raise ValueError(f"unknown baseline {self.baseline!r}; choose one of {', '.join(BASELINES)}")
        self.check_positive("batch", "minibatch_dims", "diversity_k", "imitation_samples")
        if (self.minibatch_kernels < 0 or self.diversity < 0 or self.direction < 0 or self.imitation_weight < 0
                or self.imitation_pool < 0 or self.imitation_reverse < 0 or self.kl_to_start < 0):
            raise ValueError("minibatch_kernels, diversity, direction, imitation_weight, imitation_pool, "
                             "imitation_reverse and kl_to_start must be >= 0")
        if self.imitation_reverse and not self.imitation_pool:
            raise ValueError("imitation_reverse weighs the pool's draws against the demonstrations: set imitation_pool")
        if not 0.0 <= self.ema < 1.0:
            raise ValueError(f"ema must lie in [0, 1); got {self.ema}")
        if self.diversity and not 1 <= self.diversity_k < self.batch:
            raise ValueError(f"diversity_k must lie in 1..batch-1; got {self.diversity_k}")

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
    return standardise(rewards)


def standardise(r: torch.Tensor) -> torch.Tensor:
    """z-score within the batch; a constant batch becomes 0."""
    return (r - r.mean()) / (r.std() + 1e-6)


class MinibatchDiscrimination(nn.Module):
    """Minibatch discrimination (Salimans et al. 2016, section 3.2, their eqs. without number).

    D's features ``f(x_i)`` (``A``-d) are projected by a learned tensor ``T`` to ``M_i`` (``B x C``);
    ``c_b(x_i, x_j) = exp(-||M_{i,b} - M_{j,b}||_1)`` and ``o(x_i)_b = sum_{j != i} c_b(x_i, x_j)``
    are appended to the features.  A stroke with near copies in its batch gets large ``o``; a
    batch is always all real or all written (the d-step scores them apart)."""

    def __init__(self, in_features: int, kernels: int, dims: int):
        super().__init__()
        self.kernels, self.dims = kernels, dims
        self.T = nn.Parameter(torch.randn(in_features, kernels * dims) * 0.1)

    @property
    def out_features(self) -> int:
        return self.kernels

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        m = (f @ self.T).view(-1, self.kernels, self.dims)
        l1 = (m[:, None] - m[None]).abs().sum(-1)  # [n, n, B]
        return torch.cat([f, torch.exp(-l1).sum(1) - 1.0], 1)  # minus c_b(x_i, x_i) = 1


def with_minibatch(features: int, kernels: int, dims: int) -> tuple[nn.Module, int]:
    """The layer between D's features and its output: minibatch discrimination when ``kernels``
    (and the width it hands on), else nothing."""
    if kernels < 1:
        return nn.Identity(), features
    layer = MinibatchDiscrimination(features, kernels, dims)
    return layer, features + layer.out_features


def start_reward(points: np.ndarray, human_start: np.ndarray) -> torch.Tensor:
    """1 for a stroke whose first pen-down point lies nearer the type's mean human start point
    than its last one does, else 0 (also for a stroke with no direction).

    ``points [B, n, 3]`` are the waypoints given to the robot; their pen-down points (pressure
    > 0 after clipping) are normalised into the real centrelines' frame
    (:func:`sim.strokes.dataset.normalise_centreline`), where ``human_start`` (2,) lives.  This is
    how "in accordance with human writing habits" (paper 002 section 3.2) reads for a stroke seen
    from its two ends; the studies measure direction along the whole stroke instead."""
    pts = clip_to_bounds(np.asarray(points, np.float32))
    out = np.zeros(len(pts), np.float32)
    for b, p in enumerate(pts):
        down = p[p[:, 2] > 0, :2]
        if len(down) < 2 or np.ptp(down, axis=0).max() < 1e-6:
            continue
        q = normalise_centreline(down[None])[0]
        out[b] = float(np.linalg.norm(q[0] - human_start) < np.linalg.norm(q[-1] - human_start))
    return torch.as_tensor(out)


@dataclass
class Written:
    """A batch of strokes the robot wrote: the points it was given, the W(.) images and the
    traced tip paths."""

    points: np.ndarray  # [B, n, 3] (x, y, pressure) in paper units, as given to the robot
    images: np.ndarray  # [B, 1, 28, 28] W(.) of each stroke: what D and the judge see
    tip_paths: np.ndarray  # [B, M, 3] the traced pen tip (x, y, e), e > 0 on the board


class AdversarialLearner:
    """G, D and their Adam optimisers for one stroke type; ``write`` is the robot plus W(.).

    The seed fixes G's and D's initial weights (``torch.manual_seed``) and the learner's own
    random stream ``gen`` (:func:`sim.seeding.torch_generator` of the seed and ``"training"``)
    that every training draw takes its numbers from.  ``make_d(layer, width)`` builds D with
    ``layer`` (minibatch discrimination or nothing, :func:`with_minibatch`) between its features
    and its output.  ``human_start``: the type's mean human start point, for the start reward."""

    def __init__(self, write, hp, seed: int, make_g: Callable[[], nn.Module], make_d: Callable[..., nn.Module],
                 fused: bool = False, human_start=None):
        self.hp = hp
        self.write = write
        torch.manual_seed(seed)
        self.gen = torch_generator(seed, "training")
        self.G = make_g()
        self.D = make_d(hp.minibatch_kernels, hp.minibatch_dims)
        kw = {"fused": True} if fused else {}  # fused: one kernel over all of G's parameters
        self.adam_kw = kw  # behaviour cloning's optimiser too (:meth:`imitate`)
        self.opt_g = torch.optim.Adam(self.G.parameters(), lr=hp.lr_g, **kw)
        self.opt_d = torch.optim.Adam(self.D.parameters(), lr=hp.lr_d, betas=(0.5, 0.999), **kw)
        self.G_ema = copy.deepcopy(self.G).requires_grad_(False) if hp.ema > 0 else None
        if hp.direction and human_start is None:
            raise ValueError("the start reward (direction > 0) needs the type's human_start")
        self.human_start = None if human_start is None else np.asarray(human_start, np.float32)
        self.demos = None  # (count, demonstration_data) once :meth:`imitate` has seen demonstrations
        self.G_start = None  # with kl_to_start: a frozen copy of G as the first g-step found it

    # ---------------------------------------------------------------- what a learner supplies

    def fakes(self, n: int) -> torch.Tensor:
        """Images ``[n, 1, 28, 28]`` of ``n`` freshly written strokes (the d-step's fakes)."""
        raise NotImplementedError

    def generate(self, n: int, gen: torch.Generator | None = None, net: nn.Module | None = None,
                 temperature: float = 1.0) -> Written:
        """``n`` strokes from ``net`` (default the current G; ``gen``: evaluation's own random
        numbers), sampled at ``temperature`` (1: the policy as trained; lower: less of its noise)."""
        raise NotImplementedError

    def g_step(self) -> dict:
        raise NotImplementedError

    def demonstration_data(self, demos: np.ndarray):
        """What :meth:`imitation_loss` reads of the demonstrations ``[N, points, 3]`` (paper units),
        prepared once (e.g. the frames the LSTM would see when writing them)."""
        raise NotImplementedError

    def demonstration_log_prob(self, data, idx: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``[len(idx)]`` log-likelihoods of the demonstrations ``idx`` under G's policy given
        G's ``noise`` (one row each; the same log-probability the g-step's REINFORCE weights,
        eqs. 7 / 13)."""
        raise NotImplementedError

    def imitation_loss(self, data, idx: torch.Tensor) -> torch.Tensor:
        """Minus the mean log-likelihood of the demonstrations ``idx``, each under the best of
        ``imitation_samples`` fresh noise draws (1: plain maximum likelihood, whose noise G
        learns to ignore; more: the best-of-many objective, Bhattacharyya et al. 2018, a hard-EM
        form of implicit maximum likelihood, Li and Malik 2018, under which the noise comes to
        choose the stroke's shape and its variety comes from the noise as the papers intend)."""
        if self.hp.imitation_pool:
            return self.pooled_imitation_loss(data, idx)
        m, n = self.hp.imitation_samples, len(idx)
        noise = self.noise(n * m)
        if m == 1 or not self.reselectable:
            logp = self.demonstration_log_prob(data, idx.repeat(m), noise).view(m, n)
            return -logp.amax(0).mean()
        # the max's gradient flows through the best draw alone: pick it without a graph, then
        # take the likelihood (and its gradient) of that draw only (the same loss, a graph
        # M times smaller, so M can grow at little cost)
        with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=self.select_in_bfloat16):
            best = self.demonstration_log_prob(data, idx.repeat(m), noise).float().view(m, n).argmax(0)
        chosen = noise.view(m, n, -1)[best, torch.arange(n)]
        return -self.demonstration_log_prob(data, idx, chosen).mean()

    def pooled_imitation_loss(self, data, idx: torch.Tensor) -> torch.Tensor:
        """:meth:`imitation_loss` with one pool of ``imitation_pool`` noise draws for the whole
        batch: each demonstration's likelihood under its best draw of the pool (IMLE's shared
        samples, Li and Malik 2018).  Where the likelihoods of every (draw, demonstration) pair
        come from one pass over the pool (:meth:`demonstration_log_prob_table`), best of P costs
        about what best of P / batch fresh draws each costs.

        That direction covers the demonstrations but leaves the draws no demonstration picks
        free to write anything.  ``imitation_reverse`` adds the other direction, weighted: for
        ``batch`` draws of the pool, the likelihood of the demonstration (of all of them) each
        explains best, so every noise comes to write some real stroke (the two directions of a
        Chamfer distance; the forward one alone is recall, the reverse one precision)."""
        pool, n = self.noise(self.hp.imitation_pool), len(idx)
        with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=self.select_in_bfloat16):
            best = self.demonstration_log_prob_table(data, idx, pool).float().argmax(0)
            if self.hp.imitation_reverse:
                every = torch.arange(self.demos[0])
                nearest = self.demonstration_log_prob_table(data, every, pool[:n]).float().argmax(1)
        loss = -self.demonstration_log_prob(data, idx, pool[best]).mean()
        if self.hp.imitation_reverse:
            loss = loss - self.hp.imitation_reverse * self.demonstration_log_prob(data, nearest, pool[:n]).mean()
        return loss

    def demonstration_log_prob_table(self, data, idx: torch.Tensor, pool: torch.Tensor) -> torch.Tensor:
        """``[len(pool), len(idx)]``: the log-likelihood of each demonstration ``idx`` under each
        noise draw of ``pool`` (a learner whose likelihood is one pass per draw supplies it)."""
        raise NotImplementedError(f"{type(self).__name__} has no pooled likelihood table: use imitation_samples")

    # where the CPU does bfloat16 natively (AMX / AVX-512 BF16), the search for the best draw
    # runs its matrix products in it (the GAN's M x batch rows 2.7x faster than in float32 on
    # the Xeon of DESIGN.md); the likelihood that is descended is float32 everywhere.  A near
    # tie may pick another draw than float32 would (in tests/test_strokes_imitation.py none did).
    select_in_bfloat16: bool = NATIVE_BFLOAT16

    @property
    def reselectable(self) -> bool:
        """Whether :meth:`demonstration_log_prob` is a function of its noise alone (no random
        numbers of its own), so that the best draw's likelihood can be taken again."""
        return True

    # ---------------------------------------------------------------- shared

    def generators(self) -> dict[str, nn.Module]:
        """The generators an evaluation can pick from: ``"G"`` and, with ``ema``, its average ``"EMA"``."""
        return {"G": self.G} if self.G_ema is None else {"G": self.G, "EMA": self.G_ema}

    @torch.no_grad()
    def reward(self, images) -> torch.Tensor:
        """D's output on written strokes' images, in (0, 1): the papers' reward."""
        return torch.sigmoid(self.D(torch.as_tensor(images)))

    def rewards(self, written: Written) -> tuple[torch.Tensor, torch.Tensor]:
        """(the reward G ascends, D's reward): D's alone, or with the extra rewards of the
        module docstring, each standardised within the batch and weighted."""
        r_d = self.reward(written.images)
        if not (self.hp.diversity or self.hp.direction):
            return r_d, r_d
        total = standardise(r_d)
        if self.hp.diversity:
            ent = knn_entropy_reward(torch.as_tensor(written.images)[None], self.hp.diversity_k)[0]
            total = total + self.hp.diversity * standardise(ent)
        if self.hp.direction:
            total = total + self.hp.direction * standardise(start_reward(written.points, self.human_start))
        return total, r_d

    def start_policy(self) -> nn.Module:
        """The G Algorithm 1 started from (frozen at the first call: after :meth:`imitate`, the
        cloned G), which ``kl_to_start`` holds G near."""
        if self.demos is None:
            raise RuntimeError("kl_to_start > 0 holds G near its cloned self: call imitate(demos, steps) first")
        if self.G_start is None:
            self.G_start = copy.deepcopy(self.G).requires_grad_(False)
        return self.G_start

    def reinforce_loss(self, rewards: torch.Tensor, log_prob: torch.Tensor) -> torch.Tensor:
        """Minus the papers' policy-gradient objective: ``-mean(log_prob * advantage)``."""
        return -(log_prob * advantage(rewards, self.hp.baseline)).mean()

    def ascend(self, loss: torch.Tensor, r_d: torch.Tensor) -> dict:
        """One optimiser step of G on ``loss`` (then the moving average, if any); the g-step's
        numbers (``reward``: D's mean output on the batch).  With ``imitation_weight`` the
        demonstrations' likelihood joins the loss."""
        if self.hp.imitation_weight:
            if self.demos is None:
                raise RuntimeError("imitation_weight > 0 needs demonstrations: call imitate(demos, steps) first")
            loss = loss + self.hp.imitation_weight * self.demonstration_loss()
        self.opt_g.zero_grad()
        loss.backward()
        self.opt_g.step()
        if self.G_ema is not None:
            self.average()
        return {"reward": float(r_d.mean()), "g_loss": float(loss.detach())}

    def demonstration_loss(self) -> torch.Tensor:
        """:meth:`imitation_loss` of ``batch`` demonstrations drawn from the learner's stream."""
        n, data = self.demos
        return self.imitation_loss(data, torch.randint(n, (min(self.hp.batch, n),), generator=self.gen))

    def imitate(self, demos: np.ndarray, steps: int, lr: float = 1e-3, schedule: str = "constant") -> dict:
        """Behaviour cloning (ours, not in the papers): ``steps`` Adam steps (its own optimiser,
        fused where G's is, learning rate ``lr``) on :meth:`demonstration_loss`; the moving
        average, if any, then starts at the cloned G, and the demonstrations stay for
        ``imitation_weight``'s term.  ``schedule``: the learning rate over the steps,
        ``"constant"`` or ``"cosine"`` (``lr`` at the first step, annealed to 0 at the last,
        :func:`imitation_lr_factor`).
        Returns the loss over the first and the last tenth of the steps (``steps`` may be 0)."""
        demos = np.asarray(demos, np.float32)
        if demos.ndim != 3 or demos.shape[-1] != 3 or len(demos) < 1:
            raise ValueError(f"demonstrations must be [N, points, 3]; got shape {demos.shape}")
        if schedule not in IMITATION_SCHEDULES:
            raise ValueError(f"schedule must be one of {', '.join(IMITATION_SCHEDULES)}; got {schedule!r}")
        self.demos = (len(demos), self.demonstration_data(demos))
        opt = torch.optim.Adam(self.G.parameters(), lr=lr, **self.adam_kw)
        losses = []
        for step in range(steps):
            for group in opt.param_groups:  # "constant": lr * 1.0, the same float every step
                group["lr"] = lr * imitation_lr_factor(schedule, step, steps)
            loss = self.demonstration_loss()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        if self.G_ema is not None:
            self.G_ema.load_state_dict(self.G.state_dict())
        tenth = max(1, steps // 10)
        return {"steps": steps, "loss_first": float(np.mean(losses[:tenth])) if losses else float("nan"),
                "loss_last": float(np.mean(losses[-tenth:])) if losses else float("nan")}

    @torch.no_grad()
    def average(self) -> None:
        """``theta_EMA <- ema theta_EMA + (1 - ema) theta`` over G's parameters and buffers."""
        avg = list(self.G_ema.parameters()) + [b for b in self.G_ema.buffers() if b.is_floating_point()]
        cur = list(self.G.parameters()) + [b for b in self.G.buffers() if b.is_floating_point()]
        torch._foreach_lerp_(avg, cur, 1.0 - self.hp.ema)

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

"""The losses of paper 000 as TorchRL ``LossModule``s, and the formulas they rest on.

TensorDict keys are the contract (DESIGN decision 4).  Every tensor carries a leading run
dimension ``R`` (see ``hitl.networks``); losses are averaged over a run's batch and summed over
runs, so runs stay independent.

* :func:`bradley_terry_prob` — eq. 1: ``P(x1 > x2) = exp H(x1) / (exp H(x1) + exp H(x2))``.
* :class:`PreferenceLoss` — eq. 2 / Algorithm 1 line 16, with ``mu`` = 1, 0, 0.5 (Neither never
  reaches it: pairs answered Neither are dropped before, and a NaN ``mu`` is rejected).
* :class:`DiscriminatorLoss` — eq. 7 with label smoothing (real labels ~ U[0.7, 1.2], fake
  ~ U[0.0, 0.3], section III-C).
* :func:`alpha_schedule` — eq. 13, ``alpha = i / T``; :func:`combined_reward` — eq. 12;
  :func:`standardize_rewards` — ours, each reward z-scored within its run's batch first.
* :func:`knn_entropy_reward` — ours, not in the paper: a particle estimate of the entropy of
  the written images, added to eq. 12's reward against mode collapse.
* :class:`GeneratorLoss` — eq. 11, ``-sum_n log p(xi_n | G(z_n)) r_n`` (REINFORCE), with an
  optional baseline; the density is the policy actor's (``hitl.policy``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import LossModule


def bradley_terry_prob(h1: torch.Tensor, h2: torch.Tensor) -> torch.Tensor:
    """Eq. 1: probability that the first image is preferred, from the rewards H(x1), H(x2)."""
    return torch.sigmoid(h1 - h2)  # = exp h1 / (exp h1 + exp h2), computed stably


def preference_loss(h1: torch.Tensor, h2: torch.Tensor, mu: torch.Tensor, weight=None) -> torch.Tensor:
    """Eq. 2 per pair: ``-(mu log P(x1) + (1 - mu) log P(x2))`` with ``P(x2) = 1 - P(x1)``."""
    if torch.isnan(mu).any():
        raise ValueError("mu contains NaN: a 'Neither' answer reached the preference loss")
    d = h1 - h2
    loss = -(mu * F.logsigmoid(d) + (1 - mu) * F.logsigmoid(-d))
    return loss if weight is None else loss * weight


def alpha_schedule(i: int, T: int, start: int = 0) -> float:
    """Eq. 13: ``alpha = i / T``.  With ``start > 0`` (our variant) alpha stays 0 until the
    preference network starts learning (``i = start``) and then ramps linearly to 1 at T."""
    if T <= 0:
        raise ValueError(f"T must be positive; got {T}")
    if start <= 0:
        return min(max(i / T, 0.0), 1.0)
    return min(max((i - start) / max(T - start, 1), 0.0), 1.0)


def standardize_rewards(r: torch.Tensor, std_floor: float = 0.0) -> torch.Tensor:
    """Ours (``reward_scale="standardized"``): z-score each run's rewards within its batch
    (``[R, N]``) before eq. 12 mixes them, so alpha really sets their weights; a constant row
    becomes 0.  With ``std_floor`` s > 0 a row is divided by ``max(std, s)`` instead: a spread
    below s is not blown up to unit variance (for H's reward, s in Bradley-Terry logits: a user
    whose H cannot tell the batch's images apart pulls G less)."""
    std = r.std(1, keepdim=True)
    return (r - r.mean(1, keepdim=True)) / (std.clamp_min(std_floor) if std_floor > 0 else std + 1e-6)


def pessimistic_reward(member_scores: torch.Tensor, k: float) -> torch.Tensor:
    """Ours: r^HP as the ensemble's mean minus ``k`` standard deviations (``[P, E, n] -> [P, n]``),
    a lower confidence bound on the user's utility: where H's members disagree (far from the
    answered pairs, where G would exploit H's errors) the reward is lower.  ``k = 0``: the mean."""
    mean = member_scores.mean(1)
    return mean if k == 0 else mean - k * member_scores.std(1, unbiased=False)


def combined_reward(r_hp: torch.Tensor, r_d: torch.Tensor, alpha: float) -> torch.Tensor:
    """Eq. 12: ``r = alpha r^HP + (1 - alpha) r^D``."""
    return alpha * r_hp + (1.0 - alpha) * r_d


def knn_entropy_reward(images: torch.Tensor, k: int = 3, pool: int = 2, eps: float = 1e-3) -> torch.Tensor:
    """Per-sample entropy reward ``r^ent_n = log(eps + ||phi(x_n) - phi(x_n^(k))||)`` (ours).

    ``x_n^(k)`` is the k-th nearest neighbour of ``x_n`` among its run's batch, ``phi`` a
    ``pool x pool`` average pooling (distances between blurred glyphs, not single pixels).  The
    batch mean is, up to constants and the factor of the dimension, the Kozachenko-Leonenko
    estimate of the entropy of the writing (the particle-based entropy that APT, Liu & Abbeel
    2021, uses as an intrinsic reward).  Adding ``beta r^ent`` to eq. 12's reward makes eq. 11
    maximise ``E[r] + beta H(p_G)``: a generator that ignores its noise ``z`` (mode collapse)
    is worth less than one that writes many different glyphs.

    ``images``: ``[R, N, 1, 28, 28]`` -> ``[R, N]``; runs never see each other's writing.
    """
    if images.dim() != 5:
        raise ValueError(f"images must be [R, N, 1, H, W]; got shape {tuple(images.shape)}")
    r, n = images.shape[:2]
    if not 1 <= k < n:
        raise ValueError(f"k must satisfy 1 <= k < N (the batch has N={n} images per run); got k={k}")
    x = F.avg_pool2d(images.reshape(r * n, *images.shape[2:]), pool).reshape(r, n, -1)
    # [R, N, N]; the diagonal (0) is each image's own distance
    dist = torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist")
    kth = dist.topk(k + 1, dim=-1, largest=False).values[..., k]
    return torch.log(eps + kth)


class PreferenceLoss(LossModule):
    """Eq. 2 over a batch of answered pairs.

    Keys in (``tensor_keys``): ``left``, ``right`` (images ``[R, K, 1, 28, 28]``), ``mu``
    (``[R, K]``) and an optional ``weight`` (``[R, K]``, 0 for padding).  Out:
    ``loss_preference`` (the sum over runs), ``loss_preference_per_run`` (``[R]``, detached) and
    the ``accuracy`` on the decisive pairs.
    """

    @dataclass
    class _AcceptedKeys:
        left: NestedKey = "left"
        right: NestedKey = "right"
        mu: NestedKey = "mu"
        weight: NestedKey = "weight"

    default_keys = _AcceptedKeys

    def __init__(self, preference_network: torch.nn.Module):
        super().__init__()
        self.preference_network = preference_network

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        left, right, mu = td[keys.left], td[keys.right], td[keys.mu]
        r, k = mu.shape
        h = self.preference_network(torch.cat([left, right], 1))
        w = td.get(keys.weight, torch.ones_like(mu))
        per_pair = preference_loss(h[:, :k], h[:, k:], mu, w)
        per_run = per_pair.sum(1) / w.sum(1).clamp_min(1.0)
        loss = per_run.sum()
        acc = ((h[:, :k] > h[:, k:]).float() == (mu > 0.5).float()).float()
        decisive = (mu != 0.5).float() * w
        return TensorDict(loss_preference=loss, loss_preference_per_run=per_run.detach(),
                          accuracy=(acc * decisive).sum() / decisive.sum().clamp_min(1.0))


class DiscriminatorLoss(LossModule):
    """Eq. 7 with label smoothing.  Keys in (``tensor_keys``): ``real`` and ``fake`` (images
    ``[R, n, 1, 28, 28]``).  Out: ``loss_discriminator`` (the sum over runs),
    ``loss_discriminator_per_run`` (``[R]``, detached), ``d_real``, ``d_fake``."""

    @dataclass
    class _AcceptedKeys:
        real: NestedKey = "real"
        fake: NestedKey = "fake"

    default_keys = _AcceptedKeys

    def __init__(self, discriminator: torch.nn.Module, real_label=(0.7, 1.2), fake_label=(0.0, 0.3)):
        super().__init__()
        self.discriminator = discriminator
        self.real_label, self.fake_label = real_label, fake_label

    def forward(self, td: TensorDictBase, generator: torch.Generator | None = None) -> TensorDictBase:
        real, fake = td[self.tensor_keys.real], td[self.tensor_keys.fake]
        logits = self.discriminator(torch.cat([real, fake], 1))
        n = real.shape[1]
        lo_r, hi_r = self.real_label
        lo_f, hi_f = self.fake_label
        u = torch.rand(logits.shape, generator=generator)
        target = torch.cat([lo_r + (hi_r - lo_r) * u[:, :n], lo_f + (hi_f - lo_f) * u[:, n:]], 1)
        # -[y log D + (1 - y) log(1 - D)] with D = sigmoid(logit); y > 1 is the paper's choice
        per_run = F.binary_cross_entropy_with_logits(logits, target, reduction="none").mean(1)
        loss = per_run.sum()
        with torch.no_grad():
            d = torch.sigmoid(logits)
        return TensorDict(loss_discriminator=loss, loss_discriminator_per_run=per_run.detach(), d_real=d[:, :n].mean(),
                          d_fake=d[:, n:].mean())


class GeneratorLoss(LossModule):
    """Eq. 11 (REINFORCE): ``-mean_n log pi(xi_n | z_n) (r_n - b)`` with the policy
    ``pi = N(G(z), Sigma)`` of :func:`hitl.policy.make_policy`, asked for its distribution as
    TorchRL's losses ask their actor (``get_dist``).

    Keys in: the actor's own (``z``, ``[R, N, z_dim]``) and, renamed with ``set_keys``,
    ``action`` (the raw samples ``[R, N, N_p, 3]``, scored as stored) and ``reward`` (``[R, N]``).  Out:
    ``loss_generator`` (the sum over runs), ``loss_generator_per_run`` (``[R]``, detached) and the mean
    ``log_prob``.  ``baseline``: ``"none"`` (the paper) or
    ``"mean"`` (the batch's mean reward, per run: unbiased up to O(1/N) and much lower variance).
    """

    @dataclass
    class _AcceptedKeys:
        action: NestedKey = "action"
        reward: NestedKey = "reward"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network: ProbabilisticActor, baseline: str = "mean"):
        super().__init__()
        if baseline not in ("none", "mean"):
            raise ValueError(f"baseline must be 'none' or 'mean'; got {baseline!r}")
        self.actor_network = actor_network
        self.baseline = baseline

    def log_prob(self, td: TensorDictBase) -> torch.Tensor:
        """Log density of the stored raw samples under the current policy (eq. 3), ``[R, N]``."""
        dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys))
        return dist.log_prob(td[self.tensor_keys.action])

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        reward = td[self.tensor_keys.reward]
        if self.baseline == "mean":
            reward = reward - reward.mean(1, keepdim=True)
        logp = self.log_prob(td)
        per_run = -(logp * reward.detach()).mean(1)
        loss = per_run.sum()
        return TensorDict(loss_generator=loss, loss_generator_per_run=per_run.detach(), log_prob=logp.detach().mean())

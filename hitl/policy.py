"""The policy of paper 000, ``xi ~ N(G(z), Sigma)`` (eq. 3, DESIGN decision 1), written once.

:func:`make_policy` is the one TorchRL actor of the project: a ``ProbabilisticActor`` whose
module maps the noise ``z`` (key ``"z"``) through the stacked generator ``G`` to the mean
``loc`` and the standard deviation ``scale`` of an ``IndependentNormal`` over the trajectory
``[N_p, 3]`` (``event_dim=2``), and samples the ``"action"``.  Everything that needs the policy
asks this actor: the collector writes with it, :class:`hitl.losses.GeneratorLoss` asks it for
its distribution (``get_dist``) to score the stored actions, and :func:`sample_actions` draws
evaluation writing from it with an explicit generator.

Bounding the raw sample: ``safe=False``, the raw sample is the action and the writer clips it
to eq. 4's bounds (clipping is part of the world's dynamics), so the log-probability of the raw
sample is exact.

``z`` may come flat (``[R * N, z_dim]``, the collector's batch of frames) or per run
(``[R, N, z_dim]``, the losses' batch): the module folds the leading dimensions into ``R``
runs of ``G``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import IndependentNormal, ProbabilisticActor

from hitl.networks import Generator


class RunPolicyMean(torch.nn.Module):
    """``z [..., z_dim]`` (leading dimensions ``R * N`` in run-major order) -> the per-run
    ``G(z)`` as ``loc [..., N_p, 3]`` and ``scale`` (``Sigma`` everywhere)."""

    def __init__(self, generator: Generator, runs: int, sigma: float):
        super().__init__()
        self.generator, self.runs, self.sigma = generator, int(runs), float(sigma)

    def forward(self, z: torch.Tensor):
        lead = z.shape[:-1]
        loc = self.generator(z.reshape(self.runs, -1, z.shape[-1]))
        loc = loc.reshape(*lead, *loc.shape[-2:])
        return loc, torch.full_like(loc, self.sigma)


def make_policy(generator: Generator, runs: int, sigma: float, action_spec=None) -> ProbabilisticActor:
    """The policy ``xi ~ N(G(z), Sigma)`` as a TorchRL ``ProbabilisticActor`` (keys: ``z`` in;
    ``loc``, ``scale``, ``action`` and its log-probability out)."""
    module = TensorDictModule(RunPolicyMean(generator, runs, sigma), in_keys=["z"], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"], spec=action_spec,
                              distribution_class=IndependentNormal,
                              distribution_kwargs={"event_dim": 2, "tanh_loc": False},
                              return_log_prob=True, safe=False)


@torch.no_grad()
def sample_actions(policy: ProbabilisticActor, z: torch.Tensor, generator: torch.Generator,
                   mean: bool = False) -> torch.Tensor:
    """Trajectories ``xi ~ N(G(z), Sigma)`` (or the mean ``G(z)``) for noise ``z``, drawn with
    ``generator`` so that evaluation writing never touches the training streams."""
    dist = policy.get_dist(TensorDict(z=z, batch_size=z.shape[:-1]))
    loc = dist.mean
    if mean:
        return loc
    return loc + dist.stddev * torch.randn(loc.shape, generator=generator)

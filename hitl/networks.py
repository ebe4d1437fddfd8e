"""G, D and H of paper 000 (section III-A to III-C), stacked over independent runs.

Every layer carries a leading *run* dimension ``R``: run ``r`` has its own weights, and a batch
``[R, B, ...]`` trains R independent generators (or discriminators, preference networks) in one
call — the way the ten-user study trains a hundred (user, numeral) runs at once.  With
``R = 1`` these are exactly the paper's networks.  Adam is element-wise and the losses are summed
over runs, so each run's update is the one it would get alone.

* ``G_eta(z)``: 10 -> 100 -> 50 -> 3 N_p with ReLU (section IV-A).  Its raw output is mapped to
  the trajectory mean by ``centre + half_range * tanh(.)`` so that the mean starts in the middle
  of the board and stays inside eq. 4's bounds (a parameterisation of the mean; the policy is
  still ``xi ~ N(G(z), Sigma)``, DESIGN decision 1).
* ``D_omega(x)`` and ``H_theta(x)``: conv(10 kernels 5x5, stride 2, zero padding 2) - 2x2 pool -
  conv(20 kernels 3x3, padding 1) - 2x2 pool - fc(50) - fc(1), ReLU (section III-B/C).
  D's output is a logit (``sigmoid`` gives the probability of real); H's output is the reward
  ``r^HP`` of eq. 12 and the utility in the Bradley-Terry model of eq. 1.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from sim.seeding import torch_generator
from sim.trajectory import N_P, P_MAX, XY_MAX


def _seeded_init(shape, fan_in, gen):
    bound = 1.0 / math.sqrt(fan_in)  # PyTorch's default (Kaiming-uniform a=sqrt(5)) bound
    return (torch.rand(shape, generator=gen) * 2 - 1) * bound


class RunLinear(nn.Module):
    """``y[r] = x[r] @ W[r] + b[r]`` for ``x: [R, B, in]``."""

    def __init__(self, seeds, n_in: int, n_out: int):
        super().__init__()
        ws, bs = [], []
        for gen in seeds:
            ws.append(_seeded_init((n_in, n_out), n_in, gen))
            bs.append(_seeded_init((1, n_out), n_in, gen))
        self.weight = nn.Parameter(torch.stack(ws))
        self.bias = nn.Parameter(torch.stack(bs))

    def forward(self, x):
        return torch.baddbmm(self.bias, x, self.weight)


class RunConv2d(nn.Module):
    """Per-run 2-D convolution weights, run-major: run r's kernels are rows
    ``[r * c_out, (r + 1) * c_out)``.  ``ConvCritic`` applies them as grouped convolutions
    over chunks of runs."""

    def __init__(self, seeds, c_in, c_out, k, stride=1, padding=0):
        super().__init__()
        self.R, self.c_in, self.c_out, self.stride, self.padding = len(seeds), c_in, c_out, stride, padding
        fan_in = c_in * k * k
        ws, bs = [], []
        for gen in seeds:
            ws.append(_seeded_init((c_out, c_in, k, k), fan_in, gen))
            bs.append(_seeded_init((c_out,), fan_in, gen))
        self.weight = nn.Parameter(torch.cat(ws))
        self.bias = nn.Parameter(torch.cat(bs))


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with beta1 = 0.5 (the GAN practice paper 000 follows) for stacked networks: the
    fused kernel updates every run's weights in one pass (6.6x the default per-tensor loop's
    speed on 300 stacked critics, measured; the same update in another order of float
    operations, so its bits differ)."""
    return torch.optim.Adam(params, lr=lr, betas=(0.5, 0.999), fused=True)


def run_generators(seeds, tag: str):
    """One torch.Generator per run, on the stream of the run's seed and the network's role."""
    return [torch_generator(int(s), tag) for s in seeds]


class Generator(nn.Module):
    """``G_eta(z)``: noise ``[R, B, 10]`` -> trajectory mean ``[R, B, N_p, 3]``."""

    def __init__(self, seeds, z_dim: int = 10, n_points: int = N_P, hidden=(100, 50)):
        super().__init__()
        g = run_generators(seeds, "G")
        dims = (z_dim, *hidden, 3 * n_points)
        self.layers = nn.ModuleList(RunLinear(g, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.n_points = n_points
        self.register_buffer("centre", torch.tensor([XY_MAX / 2, XY_MAX / 2, P_MAX / 2]))
        self.register_buffer("half_range", torch.tensor([XY_MAX / 2, XY_MAX / 2, P_MAX / 2]))

    def forward(self, z):
        x = z
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = F.relu(x)
        x = x.reshape(*x.shape[:-1], self.n_points, 3)
        return self.centre + self.half_range * torch.tanh(x)


class ConvCritic(nn.Module):
    """The CNN shared by ``D_omega`` and ``H_theta``: images ``[R, B, 1, 28, 28]`` -> ``[R, B]``."""

    def __init__(self, seeds, tag: str):
        super().__init__()
        g = run_generators(seeds, tag)
        self.conv1 = RunConv2d(g, 1, 10, 5, stride=2, padding=2)  # 28 -> 14, pool -> 7
        self.conv2 = RunConv2d(g, 10, 20, 3, padding=1)  # 7 -> 7, pool -> 3
        self.fc1 = RunLinear(g, 20 * 3 * 3, 50)
        self.fc2 = RunLinear(g, 50, 1)

    chunk = 8  # runs per grouped convolution: chosen by ``python -m studies.bench`` (candidates compared in one run)

    def forward(self, x):
        r, b = x.shape[:2]
        c = self.chunk
        # one split per parameter: each chunk's weights are views whose gradients autograd joins
        # with one concatenation (slicing instead would build a zero-filled full-size gradient
        # per chunk and add them up)
        w1, b1 = self.conv1.weight.split(c * 10), self.conv1.bias.split(c * 10)
        w2, b2 = self.conv2.weight.split(c * 20), self.conv2.bias.split(c * 20)
        out = []
        for k, s in enumerate(range(0, r, c)):
            e = min(s + c, r)
            # grouped layout [B, runs * C, H, W], channels-last (mkldnn's fast path)
            h = x[s:e].reshape(e - s, b, 28, 28).transpose(0, 1).contiguous(memory_format=torch.channels_last)
            h = F.conv2d(h, w1[k], b1[k], stride=2, padding=2, groups=e - s)
            # max-pooling and ReLU commute; pooling first runs ReLU on a 4x smaller tensor
            h = F.relu(F.max_pool2d(h, 2))  # 14x14 -> 7x7
            h = F.conv2d(h, w2[k], b2[k], padding=1, groups=e - s)
            h = F.relu(F.max_pool2d(h, 2))  # 7x7 -> 3x3
            out.append(h.reshape(b, e - s, -1).transpose(0, 1))
        x = F.relu(self.fc1(torch.cat(out) if len(out) > 1 else out[0]))  # [R, B, 180] -> [R, B, 50]
        return self.fc2(x).squeeze(-1)

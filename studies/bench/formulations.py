"""Formulations of the stacked critic (D and H, ``hitl.networks.ConvCritic``) compared in one
run: forward + backward of R runs on B images each, in CPU seconds, same weights, same outputs.

* grouped convolutions over chunks of c runs, weights taken by one ``split`` (what
  ``ConvCritic`` does, with ``ConvCritic.chunk`` runs per chunk), for several c;
* the same with each chunk's weights sliced (``weight[s:e]``), the earlier code: every slice's
  backward builds a zero-filled gradient of the whole weight;
* im2col (``unfold``) and one batched matrix product over runs per layer.
"""
from __future__ import annotations

import time

import torch
import torch.nn.functional as F


def _head(net, h):
    return net.fc2(F.relu(net.fc1(h))).squeeze(-1)


def sliced(net, x, chunk: int = 8):
    """The earlier ``ConvCritic.forward``: per-chunk slices of the weights."""
    r, b = x.shape[:2]
    c1, c2 = net.conv1, net.conv2
    out = []
    for s in range(0, r, chunk):
        e = min(s + chunk, r)
        h = x[s:e].reshape(e - s, b, 28, 28).transpose(0, 1).contiguous(memory_format=torch.channels_last)
        h = F.conv2d(h, c1.weight[s * 10:e * 10], c1.bias[s * 10:e * 10], stride=2, padding=2, groups=e - s)
        h = F.relu(F.max_pool2d(h, 2))
        h = F.conv2d(h, c2.weight[s * 20:e * 20], c2.bias[s * 20:e * 20], padding=1, groups=e - s)
        h = F.relu(F.max_pool2d(h, 2))
        out.append(h.reshape(b, e - s, -1).transpose(0, 1))
    return _head(net, torch.cat(out))


def unfold_bmm(net, x):
    """im2col and a batched matrix product per convolution."""
    r, b = x.shape[:2]
    u = F.unfold(x.reshape(r * b, 1, 28, 28), 5, padding=2, stride=2)  # [R B, 25, 196]
    u = u.reshape(r, b, 25, 196).transpose(2, 3).reshape(r, b * 196, 25)
    h = torch.baddbmm(net.conv1.bias.view(r, 1, 10), u, net.conv1.weight.view(r, 10, 25).transpose(1, 2))
    h = F.relu(F.max_pool2d(h.view(r * b, 14, 14, 10).permute(0, 3, 1, 2), 2))  # [R B, 10, 7, 7]
    u = F.unfold(h, 3, padding=1).reshape(r, b, 90, 49).transpose(2, 3).reshape(r, b * 49, 90)
    h = torch.baddbmm(net.conv2.bias.view(r, 1, 20), u, net.conv2.weight.view(r, 20, 90).transpose(1, 2))
    h = F.relu(F.max_pool2d(h.view(r * b, 7, 7, 20).permute(0, 3, 1, 2), 2))  # [R B, 20, 3, 3]
    return _head(net, h.reshape(r, b, 180))


def _grouped(chunk: int):
    def f(net, x):
        old = net.chunk
        net.chunk = chunk
        try:
            return net(x)
        finally:
            net.chunk = old
    return f


def candidates(runs: int) -> dict:
    out = {f"grouped, {c} runs per chunk, split weights": _grouped(c) for c in (1, 2, 4, 8, 16, 32) if c <= runs}
    out["grouped, 8 runs per chunk, sliced weights (earlier)"] = lambda net, x: sliced(net, x, 8)
    out["im2col + batched matmul"] = unfold_bmm
    return out


def compare(runs: int = 110, batch: int = 64, seconds: float = 1.0) -> list[dict]:
    """Each candidate's best forward + backward CPU seconds, and its largest output difference
    from ``ConvCritic``'s own forward."""
    from hitl.networks import ConvCritic

    net = ConvCritic(list(range(runs)), "D")
    x = torch.rand(runs, batch, 1, 28, 28, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        ref = net(x)
    rows = []
    for name, f in candidates(runs).items():
        def step(f=f):
            for p in net.parameters():
                p.grad = None
            f(net, x).sum().backward()
        step()
        best, spent, reps = float("inf"), 0.0, 0
        while spent < seconds or reps < 2:
            t = time.process_time()
            step()
            dt = time.process_time() - t
            best, spent, reps = min(best, dt), spent + dt, reps + 1
        with torch.no_grad():
            diff = float((f(net, x) - ref).abs().max())
        rows.append({"formulation": name, "cpu_s": best, "max_abs_diff": diff})
    fastest = min(r["cpu_s"] for r in rows)
    for r in rows:
        r["vs_fastest"] = r["cpu_s"] / fastest
        r["is_convcritic"] = r["formulation"] == f"grouped, {ConvCritic.chunk} runs per chunk, split weights"
    return rows

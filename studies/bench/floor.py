"""The arithmetic floor of G, D and H: their FLOPs, layer by layer, and what that arithmetic
costs on this CPU, measured in CPU time in the calling process.

Every layer of the networks is a matrix product per run (``hitl.networks``: a convolution as the
product of its im2col patches and its kernels).  A stack of R runs with B images each computes,
per layer of shape ``(M, K, N)`` per image (M output positions, K = inputs per output, N
outputs per position), the batched product ``[R, B M, K] @ [R, K, N]`` forward, and backward
``[R, K, B M] @ [R, B M, N]`` (the weights' gradient) and ``[R, B M, N] @ [R, N, K]`` (the input's,
for every layer but the first: nothing upstream of the images needs it).

Two floors, both in CPU seconds:

* **peak**: the FLOPs at the rate of a large float32 matrix product (2048x512 @ 512x512) on one
  thread: the machine's arithmetic rate, what no formulation beats;
* **size**: each product at the best rate MKL's batched matrix product reaches *at that
  product's own shape* (either orientation), the cost of the arithmetic at the sizes the
  networks use.  Thin products (K = 25, N = 10 for the first convolution) run far below peak.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

# (M, K, N) per image of each layer of D and H (hitl.networks.ConvCritic):
# conv 10@5x5 stride 2 -> 14x14 (pool -> 7x7), conv 20@3x3 -> 7x7 (pool -> 3x3), fc 180 -> 50 -> 1
CRITIC = {"conv1": (14 * 14, 1 * 5 * 5, 10), "conv2": (7 * 7, 10 * 3 * 3, 20), "fc1": (1, 180, 50), "fc2": (1, 50, 1)}


def generator_layers(z_dim: int = 10, n_points: int = 6, hidden=(100, 50)) -> dict[str, tuple[int, int, int]]:
    """G's layers (10 -> 100 -> 50 -> 3 N_p), one output position each."""
    dims = (z_dim, *hidden, 3 * n_points)
    return {f"fc{i + 1}": (1, a, b) for i, (a, b) in enumerate(zip(dims[:-1], dims[1:]))}


def layer_flops(layers: dict) -> list[int]:
    """Forward FLOPs (2 per multiply-add) of each layer on one image."""
    return [2 * m * k * n for m, k, n in layers.values()]


def fwd_bwd_flops(layers: dict) -> int:
    """Forward + backward of one image: the weights' gradient of every layer and the input's of
    every layer but the first, each as dear as the forward product."""
    f = layer_flops(layers)
    return 3 * sum(f) - f[0]


@dataclass(frozen=True)
class Product:
    """One batched matrix product ``[runs, m, k] @ [runs, k, n]``."""

    runs: int
    m: int
    k: int
    n: int

    @property
    def flops(self) -> int:
        return 2 * self.runs * self.m * self.k * self.n


def products(layers: dict, runs: int, batch: int, backward: bool) -> list[Product]:
    """The products of one forward (and backward) pass of ``runs`` stacked networks on ``batch``
    images each."""
    out = []
    for i, (m, k, n) in enumerate(layers.values()):
        out.append(Product(runs, batch * m, k, n))
        if backward:
            out.append(Product(runs, k, batch * m, n))  # the weights' gradient
            if i > 0:
                out.append(Product(runs, batch * m, n, k))  # the input's gradient
    return out


def _cpu_best(fn, seconds: float, min_reps: int = 3) -> float:
    """Best CPU seconds of one call of ``fn`` (after a warm-up), each timing over enough calls
    to last a millisecond (the process clock's resolution is a microsecond or so)."""
    fn()
    inner = 1
    while True:
        t = time.process_time()
        for _ in range(inner):
            fn()
        if time.process_time() - t >= 1e-3 or inner >= 1 << 16:
            break
        inner *= 4
    best, spent, reps = float("inf"), 0.0, 0
    while spent < seconds or reps < min_reps:
        t = time.process_time()
        for _ in range(inner):
            fn()
        dt = time.process_time() - t
        best, spent, reps = min(best, dt / inner), spent + dt, reps + 1
    return best


def peak_rate(seconds: float = 0.5) -> float:
    """FLOP per CPU second of a large float32 matrix product on one thread."""
    import torch

    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(2048, 512, generator=g), torch.randn(512, 512, generator=g)
    return 2 * 2048 * 512 * 512 / _cpu_best(lambda: torch.mm(a, b), seconds, 5)


@lru_cache(maxsize=None)
def product_rate(p: Product, seconds: float = 0.2) -> float:
    """FLOP per CPU second of the product at its own shape, the faster orientation (``A B`` or
    ``(B^T A^T)^T``): ``torch.bmm`` on one thread."""
    import torch

    g = torch.Generator().manual_seed(0)
    best = float("inf")
    for m, k, n in ((p.m, p.k, p.n), (p.n, p.k, p.m)):
        a, b = torch.randn(p.runs, m, k, generator=g), torch.randn(p.runs, k, n, generator=g)
        best = min(best, _cpu_best(lambda a=a, b=b: torch.bmm(a, b), seconds))
    return p.flops / best


@dataclass
class Floor:
    """FLOPs of a part and its two floors in CPU seconds."""

    flops: int
    peak_s: float
    size_s: float

    def __add__(self, other: "Floor") -> "Floor":
        return Floor(self.flops + other.flops, self.peak_s + other.peak_s, self.size_s + other.size_s)

    def __mul__(self, k: float) -> "Floor":
        return Floor(int(self.flops * k), self.peak_s * k, self.size_s * k)


ZERO = Floor(0, 0.0, 0.0)


def floor_of(layers: dict, runs: int, batch: int, backward: bool, peak: float) -> Floor:
    """The floors of one pass of ``runs`` stacked networks on ``batch`` images each."""
    if runs == 0 or batch == 0:
        return ZERO
    ps = products(layers, runs, batch, backward)
    flops = sum(p.flops for p in ps)
    return Floor(flops, flops / peak, sum(p.flops / product_rate(p) for p in ps))

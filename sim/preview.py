"""``python -m sim.preview``: a picture of the writing world.

Renders, through the fast writer and W(.), random trajectories and hand-made ones (a "1", a
"7", a "0") next to real MNIST digits of the same numerals, as one PNG.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.datasets import mnist_5k
from sim.trajectory import P_MAX, XY_MAX
from sim.writers import make_writer

# hand-made six-point trajectories (x, y, pressure): what a person would draw
HAND_MADE = {
    1: [(11, 7, 1.5), (15, 3, 2.5), (15, 10, 3), (15, 17, 3), (15, 24, 3), (15, 25, 2)],
    7: [(6, 4, 2.5), (14, 4, 3), (22, 4, 3), (19, 11, 3), (16, 18, 3), (13, 25, 2.5)],
    0: [(14, 3, 2.5), (22, 10, 3), (20, 22, 3), (10, 23, 3), (6, 10, 3), (14, 3, 2.5)],
}


def random_trajectories(n: int, rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(4, XY_MAX - 4, size=(n, 6, 2))
    p = rng.uniform(0.5, P_MAX, size=(n, 6, 1))
    return np.concatenate([xy, p], -1).astype(np.float32)


def preview(out: Path, writer: str = "fast", seed: int = 0, n_random: int = 8) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    w = make_writer(writer)
    rand = w.write(random_trajectories(n_random, rng)).images[:, 0]
    hand = {k: w.write(np.asarray([v], np.float32)).images[0, 0] for k, v in HAND_MADE.items()}
    mnist = mnist_5k()
    fig, axes = plt.subplots(3, n_random, figsize=(1.3 * n_random, 4.4))
    for j in range(n_random):
        axes[0, j].imshow(rand[j], cmap="gray", vmin=0, vmax=1)
    for j, (k, img) in enumerate(hand.items()):
        axes[1, 2 * j].imshow(img, cmap="gray", vmin=0, vmax=1)
        axes[1, 2 * j].set_title(f"written {k}", fontsize=8)
        real = mnist.of(k)[rng.integers(0, 500)][0]
        axes[1, 2 * j + 1].imshow(real, cmap="gray", vmin=0, vmax=1)
        axes[1, 2 * j + 1].set_title(f"MNIST {k}", fontsize=8)
    for j in range(n_random):
        k = list(HAND_MADE)[j % 3]
        axes[2, j].imshow(mnist.of(k)[rng.integers(0, 500)][0], cmap="gray", vmin=0, vmax=1)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes[1, 2 * len(hand):]:
        ax.axis("off")
    axes[0, 0].set_ylabel("random", fontsize=8)
    axes[1, 0].set_ylabel("hand-made", fontsize=8)
    axes[2, 0].set_ylabel("MNIST", fontsize=8)
    fig.suptitle(f"{writer} writer + W(.) against real MNIST", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None):
    from sim.errors import Parser

    ap = Parser(prog="python -m sim.preview", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/preview.png"), help="the PNG (default out/preview.png)")
    ap.add_argument("--writer", default="fast", choices=["fast", "arm"], help="the writer (default fast)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random trajectories shown (default 0)")
    args = ap.parse_args(argv)
    print(preview(args.out, args.writer, args.seed))


if __name__ == "__main__":
    main()

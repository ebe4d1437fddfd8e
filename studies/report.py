"""Plain outputs for people: markdown and CSV tables, PNG grids and curves."""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np


def fmt(v, digits: int = 2) -> str:
    if isinstance(v, (float, np.floating)):
        return "nan" if not np.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence], bold_min: bool = False,
                   digits: int = 2, skip_cols: int = 1) -> str:
    """A markdown table; with ``bold_min`` the smallest number of each row is in bold."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for row in rows:
        cells = [fmt(v, digits) for v in row]
        if bold_min:
            nums = [(float(v), j) for j, v in enumerate(row) if j >= skip_cols and isinstance(v, (float, int, np.floating))
                    and np.isfinite(v)]
            if nums:
                j = min(nums)[1]
                cells[j] = f"**{cells[j]}**"
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def write_csv(path: Path, headers: Sequence[str], rows: Sequence[Sequence]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(headers)
        for row in rows:
            w.writerow([fmt(v, 4) if isinstance(v, (float, np.floating)) else v for v in row])
    return path


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as PNG (folders made as needed) and free it."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def grid(images: np.ndarray, pad: int = 1) -> np.ndarray:
    """``[rows, cols, 28, 28]`` in [0, 1] -> one uint8 mosaic."""
    r, c, h, w = images.shape
    out = np.full((r * (h + pad) + pad, c * (w + pad) + pad), 40, np.uint8)
    for i in range(r):
        for j in range(c):
            y, x = pad + i * (h + pad), pad + j * (w + pad)
            out[y:y + h, x:x + w] = np.round(np.clip(images[i, j], 0, 1) * 255).astype(np.uint8)
    return out


def save_grid_figure(path: Path, panels: dict[str, np.ndarray], title: str, ncols: int = 2) -> Path:
    """Several labelled mosaics (name -> [rows, cols, 28, 28]) in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(panels)
    ncols = min(ncols, n)
    nrows = int(np.ceil(n / ncols))
    r, c = next(iter(panels.values())).shape[:2]
    w = 4.2  # inches per panel; height follows the mosaic's aspect ratio plus a title line
    fig, axes = plt.subplots(nrows, ncols, figsize=(w * ncols, (w * r / c + 0.4) * nrows + 0.5), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (name, imgs) in zip(axes.flat, panels.items()):
        ax.imshow(grid(imgs), cmap="gray", vmin=0, vmax=255)
        ax.set_title(name, fontsize=9)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def save_curves(path: Path, curves: dict[str, tuple[Sequence[float], Sequence[float]]], title: str,
                xlabel: str, ylabel: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, (x, y) in curves.items():
        ax.plot(x, y, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def save_heatmap(path: Path, matrix: np.ndarray, labels: Sequence[str], title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    im = ax.imshow(matrix, cmap="viridis")
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    for i in range(len(labels)):
        for j in range(len(labels)):
            ax.text(j, i, f"{matrix[i, j]:.0f}", ha="center", va="center", fontsize=6, color="w")
    fig.colorbar(im, ax=ax)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)

"""A small CNN image classifier for 28x28 glyphs, and its training recipe.

Three roles use this architecture with *separate* weights and seeds (DESIGN decision 8: the
judge must be independent of what is judged): the FID/KID feature network of ``studies``,
the oracles' legibility gate, and the stroke-type classifier of the strokes studies.  The
learner's discriminator is a different network altogether (``hitl``).

Training uses small random affine augmentation (shift, rotation, scale, shear), which brings a
classifier trained on 4,000 MNIST digits to about 98% held-out accuracy.
"""
from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sim.files import Lock, write_atomic


def max_pool_2x2(x: torch.Tensor) -> torch.Tensor:
    """``F.max_pool2d(x, 2)``, the same numbers, for every 2x2 pooling of the CNNs here.

    Outside autograd it is two strided maxima, about 6x faster on one CPU core (measured:
    7 ms against 42 ms for ``[200, 32, 28, 28]``; the judge scores every candidate's strokes).
    Where a gradient is wanted it is ``F.max_pool2d`` itself: its gradient goes to one element
    of a tie, ``torch.maximum``'s is split between them, and training must not change."""
    if torch.is_grad_enabled() and x.requires_grad:
        return F.max_pool2d(x, 2)
    x = x[..., :x.shape[-2] // 2 * 2, :x.shape[-1] // 2 * 2]  # max_pool2d drops an odd last row / column
    x = torch.maximum(x[..., 0::2], x[..., 1::2])
    return torch.maximum(x[..., 0::2, :], x[..., 1::2, :])


class GlyphClassifier(nn.Module):
    """conv(32, 3x3) - pool - conv(64, 3x3) - pool - fc(128) - fc(n_classes)."""

    feature_dim = 128

    def __init__(self, n_classes: int = 10):
        super().__init__()
        self.n_classes = n_classes
        self.conv1 = nn.Conv2d(1, 32, 3, padding=1)
        self.conv2 = nn.Conv2d(32, 64, 3, padding=1)
        self.fc1 = nn.Linear(64 * 7 * 7, self.feature_dim)
        self.fc2 = nn.Linear(self.feature_dim, n_classes)
        self.drop = nn.Dropout(0.3)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Penultimate activations ``[B, 128]``: the feature space of FID and KID."""
        x = max_pool_2x2(F.relu(self.conv1(x)))
        x = max_pool_2x2(F.relu(self.conv2(x)))
        return F.relu(self.fc1(x.flatten(1)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.drop(self.features(x)))

    @torch.no_grad()
    def predict_proba(self, images) -> np.ndarray:
        """Class probabilities for images ``[B, 1, 28, 28]`` (numpy or torch)."""
        self.eval()
        x = torch.as_tensor(np.asarray(images, dtype=np.float32))
        out = [F.softmax(self(x[i:i + 2048]), -1) for i in range(0, len(x), 2048)]
        return torch.cat(out).numpy() if out else np.zeros((0, self.n_classes), np.float32)


def random_affine(x: torch.Tensor, gen: torch.Generator, shift=2.0, rot=12.0, scale=0.1, shear=0.15):
    """Augment a batch by random affine maps (pixels of shift, degrees of rotation)."""
    b = x.shape[0]
    u = lambda: torch.rand(b, generator=gen) * 2 - 1  # noqa: E731
    a = torch.deg2rad(u() * rot)
    s = 1 + u() * scale
    sh = u() * shear
    tx, ty = u() * shift * 2 / 28, u() * shift * 2 / 28
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = torch.cos(a) / s
    theta[:, 0, 1] = -torch.sin(a) / s + sh
    theta[:, 1, 0] = torch.sin(a) / s
    theta[:, 1, 1] = torch.cos(a) / s
    theta[:, 0, 2] = tx
    theta[:, 1, 2] = ty
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, align_corners=False, padding_mode="zeros")


def train_classifier(images, labels, n_classes: int = 10, seed: int = 0, epochs: int = 12,
                     batch_size: int = 64, lr: float = 2e-3, augment: bool = True,
                     progress: bool = False) -> GlyphClassifier:
    """Train a :class:`GlyphClassifier` with Adam; deterministic given ``seed``."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    x = torch.as_tensor(np.asarray(images, dtype=np.float32))
    y = torch.as_tensor(np.asarray(labels, dtype=np.int64))
    if x.ndim != 4 or x.shape[1:] != (1, 28, 28):
        raise ValueError(f"images must be [N, 1, 28, 28]; got {tuple(x.shape)}")
    model = GlyphClassifier(n_classes)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs * ((len(x) + batch_size - 1) // batch_size))
    it = range(epochs)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="classifier", leave=False)
    for _ in it:
        model.train()
        perm = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), batch_size):
            idx = perm[i:i + batch_size]
            xb = random_affine(x[idx], gen) if augment else x[idx]
            loss = F.cross_entropy(model(xb), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    model.eval()
    return model


def accuracy(model: GlyphClassifier, images, labels) -> float:
    return float((model.predict_proba(images).argmax(-1) == np.asarray(labels)).mean())


def cache_dir() -> Path:
    """Where trained judges are kept between runs (``WRITING_LAB_CACHE`` or ~/.cache)."""
    return Path(os.environ.get("WRITING_LAB_CACHE", Path.home() / ".cache" / "writing-lab"))


def cached_classifier(role: str, images, labels, n_classes: int = 10, seed: int = 0,
                      epochs: int = 12, progress: bool = False) -> GlyphClassifier:
    """Train once per (role, data, seed, epochs) and keep the weights on disk (weights_only).
    The weights do not depend on the caller's thread count or random state (:func:`cached_module`),
    so whichever program fills the cache first, every later one reads the same judge."""
    images = np.ascontiguousarray(images, dtype=np.float32)
    labels = np.ascontiguousarray(labels, dtype=np.int64)
    h = hashlib.sha1()
    for part in (role.encode(), images.tobytes(), labels.tobytes(), f"{n_classes}/{seed}/{epochs}/v2".encode()):
        h.update(part)
    return cached_module(cache_dir() / f"{role}-{h.hexdigest()[:16]}.pt", lambda: GlyphClassifier(n_classes),
                         lambda: train_classifier(images, labels, n_classes, seed=seed, epochs=epochs,
                                                  progress=progress))


def cached_module(path: Path, empty, train) -> torch.nn.Module:
    """A trained module kept on disk: ``empty()`` with the weights at ``path`` (weights_only), or
    ``train()``'s module, saved there atomically.  Returned in eval mode.

    ``train()`` runs on one thread and with the caller's random state set aside: a parallel
    reduction sums in another order on two threads than on one (the strokes judge trained on two
    threads differed from the one-thread judge by up to 0.1 in a weight, and the long
    left-falling stroke's floor read 4.84 against 4.74), and a
    training that reseeds torch would leave a first run (which trains) on another random
    stream than the runs after it (which load).  Either would make a study's numbers depend on
    what filled the cache.

    Two processes that want the same judge at once (two studies, two test workers) train it
    once: the second waits on the entry's lock file and then loads the first one's weights."""
    model = _load_cached(path, empty)
    if model is not None:
        return model
    with Lock(path.with_name(path.name + ".lock"), f"training the judge {path.name}", wait=True):
        model = _load_cached(path, empty)  # trained by whoever held the lock before us
        if model is not None:
            return model
        model = trained_alone(train)
        buffer = io.BytesIO()
        torch.save(model.state_dict(), buffer)
        write_atomic(path, buffer.getvalue())
    return model.eval()


def _load_cached(path: Path, empty) -> torch.nn.Module | None:
    """``empty()`` with the weights at ``path``, or None where there are none (or they are stale
    or truncated: the caller retrains and overwrites them)."""
    if not path.exists():
        return None
    model = empty()
    try:
        model.load_state_dict(torch.load(path, weights_only=True))
    except Exception:
        return None
    return model.eval()


def trained_alone(train):
    """``train()`` on one torch thread with the global random state forked (both restored)."""
    threads = torch.get_num_threads()
    with torch.random.fork_rng(devices=[]):
        torch.set_num_threads(1)
        try:
            return train()
        finally:
            torch.set_num_threads(threads)

"""Image encoders pretrained on public handwriting, for preference models that read images only
(DESIGN decision 10: a model may be pretrained on the public data, never on an oracle).

* :func:`eigendigits` -- the leading principal components of the project's MNIST digits
  ("eigen-digits", Turk & Pentland's eigenfaces for glyphs): a linear encoder that keeps the
  directions in which human handwriting varies most (slant, width, thickness, loop size come
  first).  ``featurize(images [M, 1, 28, 28], numerals [M]) -> [M, k]``, the signature
  :class:`hitl.preference.DescriptorPreferenceLearner` takes, so a Bradley-Terry head over the
  encoder's features is that learner with this featurizer.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=4)
def _mnist_components(k: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean image ``[784]``, top-k principal directions ``[k, 784]``) of the MNIST training digits."""
    from sim.datasets import mnist_5k, stratified_split

    train = stratified_split(mnist_5k(), 0.2, seed=0)[0]  # the training split every judge uses
    x = train.images.reshape(len(train.images), -1).astype(np.float64)  # [0, 1], white ink on black
    mean = x.mean(0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    return mean, vt[:k].copy()


def eigendigits(k: int = 8):
    """A featurizer: each image's coordinates on the top ``k`` principal components of MNIST."""
    if not 1 <= int(k) <= 784:
        raise ValueError(f"eigendigits: k must be in 1..784; got {k}")
    mean, v = _mnist_components(int(k))

    def featurize(images, numerals=None) -> np.ndarray:
        x = np.asarray(images, np.float64).reshape(len(images), -1)
        return (x - mean) @ v.T
    featurize.components = int(k)
    return featurize


# --------------------------------------------------------------------------- a style autoencoder
#
# A small convolutional autoencoder trained to reconstruct the MNIST training digits under
# random handwriting augmentations (shear and rotation: slant; anisotropic scale: width;
# dilation and erosion: stroke thickness), so that its code keeps what makes two writings of
# one numeral differ, which a digit classifier is trained to forget.  Frozen, it is the
# encoder of a Bradley-Terry head (``DescriptorPreferenceLearner``), as reward models are
# heads on pretrained representations.  Trained once per (k, seed) and kept on disk.

AE_EPOCHS = 15


def _augment(x, rng):
    """Random shear / rotation / scale and thickness of images ``[n, 28, 28]`` (float32, 0..1)."""
    import cv2

    out = np.empty_like(x)
    kernel = np.ones((2, 2), np.uint8)
    for i, img in enumerate(x):
        shear, rot = rng.uniform(-0.4, 0.4), rng.uniform(-12, 12)
        sx, sy = np.exp(rng.uniform(-0.25, 0.25)), np.exp(rng.uniform(-0.15, 0.15))
        a = cv2.getRotationMatrix2D((14, 14), rot, 1.0)[:, :2] @ np.array([[sx, shear], [0, sy]])
        m = np.concatenate([a, (np.array([14.0, 14.0]) - a @ np.array([14.0, 14.0]))[:, None]], 1)
        y = cv2.warpAffine(img, m, (28, 28), flags=cv2.INTER_LINEAR)
        t = rng.integers(3)
        if t == 1:
            y = cv2.dilate(y, kernel)
        elif t == 2:
            y = cv2.erode(y, kernel)
        out[i] = y
    return out


def _autoencoder_modules(k: int):
    import torch.nn as nn

    enc = nn.Sequential(nn.Conv2d(1, 16, 4, 2, 1), nn.ReLU(), nn.Conv2d(16, 32, 4, 2, 1), nn.ReLU(),
                        nn.Flatten(), nn.Linear(32 * 7 * 7, k))
    dec = nn.Sequential(nn.Linear(k, 32 * 7 * 7), nn.ReLU(), nn.Unflatten(1, (32, 7, 7)),
                        nn.ConvTranspose2d(32, 16, 4, 2, 1), nn.ReLU(), nn.ConvTranspose2d(16, 1, 4, 2, 1))
    return enc, dec


def _train_autoencoder(k: int, seed: int):
    import torch
    import torch.nn.functional as F

    from sim.datasets import mnist_5k, stratified_split

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    enc, dec = _autoencoder_modules(k)
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=2e-3)
    train = stratified_split(mnist_5k(), 0.2, seed=0)[0].images[:, 0].astype(np.float32)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(AE_EPOCHS):
        x = torch.as_tensor(_augment(train, rng))[:, None]
        for idx in torch.randperm(len(x), generator=gen).split(64):
            logits = dec(enc(x[idx]))
            loss = F.binary_cross_entropy_with_logits(logits, x[idx].clamp(0, 1))
            opt.zero_grad()
            loss.backward()
            opt.step()
    return enc.eval()


@lru_cache(maxsize=4)
def _cached_encoder(k: int, seed: int):
    import hashlib

    from sim.classifier import cache_dir, cached_module

    def train():  # cached_module trains it on one thread, the caller's random state set aside
        return _train_autoencoder(k, seed)

    tag = hashlib.sha1(f"autoencoder/{k}/{seed}/{AE_EPOCHS}/v1".encode()).hexdigest()[:16]
    return cached_module(cache_dir() / f"style-autoencoder-{tag}.pt", lambda: _autoencoder_modules(k)[0], train)


def style_autoencoder(k: int = 16, seed: int = 0):
    """A featurizer: each image's code in the style autoencoder (``k`` numbers, image only)."""
    if not 1 <= int(k) <= 256:
        raise ValueError(f"style_autoencoder: k must be in 1..256; got {k}")

    def featurize(images, numerals=None) -> np.ndarray:
        import torch

        enc = _cached_encoder(int(k), int(seed))
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(images, np.float32)).reshape(len(images), 1, 28, 28)
            return enc(x).double().numpy()
    featurize.components = int(k)
    return featurize

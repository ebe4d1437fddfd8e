"""An independent reader of written numerals: does the writing still read as its numeral?

Issue 16's readability ruler.  It must be neither the FID feature network nor the oracles'
legibility judge (DESIGN decision 8: the judge independent of what is judged), and it must not
be something the learner was trained against, so it is no network at all: a k-nearest-neighbour
classifier on the project's MNIST digits (``sim.datasets.load_digits``), on pixels blurred by
a Gaussian of ``sigma`` pixels and scaled to unit length (cosine distance), ``k`` neighbours
voting.  It has no seed and nothing to train.

Its settings were chosen on MNIST alone, by held-out accuracy on the project's 80 / 20 split
(never on a study's writing): raw pixels 5-NN 0.936; blurred (sigma 1) and cosine, 5-NN 0.958
(:func:`heldout_recall` reproduces the figure).  A study's readability is the fraction of a
run's final samples that the reader reads as the run's numeral.
"""
from __future__ import annotations

import cv2
import numpy as np

SIGMA = 1.0  # Gaussian blur, pixels
K = 5  # neighbours voting


def _features(images, sigma: float) -> np.ndarray:
    x = np.asarray(images, np.float32)
    if x.ndim == 4:
        x = x[:, 0]
    if x.ndim != 3 or x.shape[1:] != (28, 28):
        raise ValueError(f"the reader reads 28x28 images [n, 28, 28] or [n, 1, 28, 28]; got shape {np.shape(images)}")
    if sigma > 0:
        x = np.stack([cv2.GaussianBlur(i, (0, 0), sigma) for i in x]) if len(x) else x
    f = x.reshape(len(x), -1).astype(np.float64)
    norm = np.linalg.norm(f, axis=1, keepdims=True)
    return f / np.where(norm > 0, norm, 1.0)  # a blank image stays all zeros: equally far from every digit


class KnnReader:
    """``reader(images) -> labels``: the majority of the k nearest MNIST digits (ties: the
    smaller label, ``np.bincount(...).argmax()``)."""

    def __init__(self, images, labels, k: int = K, sigma: float = SIGMA):
        labels = np.asarray(labels, np.int64)
        if len(images) != len(labels):
            raise ValueError(f"{len(images)} images but {len(labels)} labels")
        if not 1 <= k <= len(labels):
            raise ValueError(f"k must lie in 1..{len(labels)} (the reference digits); got {k}")
        self.k, self.sigma, self.labels = k, sigma, labels
        self.ref = _features(images, sigma)

    @classmethod
    def for_digits(cls, data=None, k: int = K, sigma: float = SIGMA) -> "KnnReader":
        """On all of the project's MNIST digits."""
        from sim.datasets import load_digits

        data = data or load_digits()
        return cls(data.images, data.labels, k, sigma)

    def __call__(self, images, chunk: int = 2048) -> np.ndarray:
        f = _features(images, self.sigma)
        out = np.empty(len(f), np.int64)
        for s in range(0, len(f), chunk):
            sim = f[s:s + chunk] @ self.ref.T  # cosine similarity: nearest = largest
            idx = np.argpartition(-sim, self.k - 1, axis=1)[:, :self.k]
            votes = self.labels[idx]
            out[s:s + chunk] = [np.bincount(v, minlength=10).argmax() for v in votes]
        return out

    def readability(self, images, numeral: int) -> float:
        """Fraction of ``images`` read as ``numeral``."""
        if len(images) == 0:
            raise ValueError("readability of no images")
        return float((self(images) == numeral).mean())


def heldout_recall(k: int = K, sigma: float = SIGMA, seed: int = 0, data=None) -> dict:
    """The reader's ceiling: trained on 80% of MNIST, the fraction of the held-out 20% of each
    digit it reads right (``{digit: recall}``, and ``"all"``: the accuracy over every digit)."""
    from sim.datasets import load_digits, stratified_split

    train, test = stratified_split(data or load_digits(), 0.2, seed=seed)
    right = KnnReader(train.images, train.labels, k, sigma)(test.images) == test.labels
    out = {int(d): float(right[test.labels == d].mean()) for d in np.unique(test.labels)}
    out["all"] = float(right.mean())
    return out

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

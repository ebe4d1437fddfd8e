"""Distances between sets of written glyphs: Frechet distance (FID) and kernel distance (KID).

DESIGN decision 8.  Features come from a :class:`~sim.classifier.GlyphClassifier` trained on the
project's own data (Inception weights cannot be downloaded here; a domain classifier is the
usual practice for MNIST), with its own seed, independent of the learner's discriminator and of
the oracles' legibility gate.

Paper 000 eq. 14 is misprinted: it reads ``||m||^2``; the Frechet distance is
``d^2 = ||m - m_w||^2 + Tr(C + C_w - 2 (C C_w)^{1/2})``, implemented here in float64 with the
trace of the square root taken from the eigenvalues of ``C C_w`` (real and non-negative for
two covariance matrices, up to rounding).  Compare FIDs only at equal sample counts: the
estimator is biased by ``1/n``; :func:`fid` enforces it unless told otherwise.
"""
from __future__ import annotations

import numpy as np
import torch

from sim.classifier import GlyphClassifier, cached_classifier
from sim.datasets import load_digits, stratified_split


def frechet_distance(mu1, cov1, mu2, cov2) -> float:
    """Eq. 14 (corrected): ``||mu1 - mu2||^2 + Tr(C1 + C2 - 2 sqrt(C1 C2))`` in float64."""
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    cov1, cov2 = np.asarray(cov1, np.float64), np.asarray(cov2, np.float64)
    if mu1.shape != mu2.shape or cov1.shape != cov2.shape or cov1.shape != mu1.shape * 2:
        raise ValueError(f"shape mismatch: means {mu1.shape}, {mu2.shape}; covariances {cov1.shape}, {cov2.shape}")
    eig = np.linalg.eigvals(cov1 @ cov2)
    tr_sqrt = np.sqrt(np.clip(eig.real, 0.0, None)).sum()
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(cov1) + np.trace(cov2) - 2.0 * tr_sqrt)


def feature_stats(features) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(features, np.float64)
    if f.ndim != 2 or len(f) < 2:
        raise ValueError(f"need at least 2 feature vectors [n, d]; got shape {f.shape}")
    return f.mean(0), np.cov(f, rowvar=False)


def fid(features_a, features_b, allow_unequal: bool = False) -> float:
    """FID between two feature sets of equal size (the estimator's bias depends on n)."""
    if len(features_a) != len(features_b) and not allow_unequal:
        raise ValueError(f"FID compares equal sample counts; got {len(features_a)} and {len(features_b)}")
    return frechet_distance(*feature_stats(features_a), *feature_stats(features_b))


def kid(features_a, features_b, n_subsets: int = 20, subset_size: int = 100, seed: int = 0) -> float:
    """Kernel Inception Distance: unbiased MMD^2 with the cubic polynomial kernel
    ``k(x, y) = (x.y / d + 1)^3``, averaged over random subsets (Binkowski et al. 2018)."""
    a, b = np.asarray(features_a, np.float64), np.asarray(features_b, np.float64)
    d = a.shape[1]
    m = min(subset_size, len(a), len(b))
    if m < 2:
        raise ValueError("KID needs at least 2 samples per set")
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n_subsets):
        x = a[rng.choice(len(a), m, replace=False)]
        y = b[rng.choice(len(b), m, replace=False)]
        kxx, kyy, kxy = (x @ x.T / d + 1), (y @ y.T / d + 1), (x @ y.T / d + 1)
        kxx, kyy, kxy = kxx * kxx * kxx, kyy * kyy * kyy, kxy * kxy * kxy
        vals.append((kxx.sum() - np.trace(kxx)) / (m * (m - 1)) + (kyy.sum() - np.trace(kyy)) / (m * (m - 1))
                    - 2 * kxy.mean())
    return float(np.mean(vals))


# within-set variety (issues 16 and 20): how far apart a set's samples lie in the judge's features


def mean_pairwise_distance(features: np.ndarray) -> float:
    """Mean Euclidean distance over all pairs of rows of ``features [n, d]`` (float64)."""
    f = np.asarray(features, np.float64)
    if len(f) < 2:
        raise ValueError(f"variety needs at least two samples; got {len(f)}")
    sq = (f * f).sum(1)
    d2 = np.clip(sq[:, None] + sq[None] - 2 * f @ f.T, 0.0, None)
    iu = np.triu_indices(len(f), 1)
    return float(np.sqrt(d2[iu]).mean())


def variety(written_features: np.ndarray, real_features: np.ndarray, allow_unequal: bool = False) -> float:
    """Variety of a written set relative to a reference set of equal count (real strokes, MNIST
    digits, the discriminator-only model's writing): ~1 for a set like the reference, 0 for a
    collapsed generator (every sample the same).  The mean over all pairs is unbiased for any
    count of two or more; ``allow_unequal`` lets the counts differ (model selection's reference)."""
    if len(written_features) != len(real_features) and not allow_unequal:
        raise ValueError(f"variety compares equal counts; got {len(written_features)} and {len(real_features)}")
    return mean_pairwise_distance(written_features) / mean_pairwise_distance(real_features)


class FeatureExtractor:
    """The FID judge: a digit classifier's penultimate features (its own seed and role)."""

    def __init__(self, model: GlyphClassifier):
        self.model = model.eval()

    @classmethod
    def for_digits(cls, seed: int = 101, data=None, progress: bool = False) -> "FeatureExtractor":
        """Trained on the train split of the project's MNIST (cached on disk)."""
        data = data or load_digits()
        train, _ = stratified_split(data, 0.2, seed=0)
        return cls(cached_classifier("fid", train.images, train.labels, 10, seed=seed, progress=progress))

    @torch.no_grad()
    def __call__(self, images) -> np.ndarray:
        x = torch.as_tensor(np.asarray(images, np.float32))
        if x.ndim == 3:
            x = x[:, None]
        return torch.cat([self.model.features(x[i:i + 2048]) for i in range(0, len(x), 2048)]).double().numpy()

"""Do the learned styles follow the users?  FID between writing sets and a permutation test.

Each numeral gives a set of writing samples per (user, seed).  Intra-user distance: FID between
two seeds of the same user (the noise of training itself); inter-user distance: FID between
different users.  The statistic is their ratio, ``mean inter / mean intra``, averaged over
numerals; under the null hypothesis (users do not matter) the user labels of the sets are
exchangeable, so the p-value comes from shuffling the labels within each numeral
(``(1 + #{perm >= observed}) / (1 + n_perm)``).
"""
from __future__ import annotations

import numpy as np

from studies.metrics import feature_stats, frechet_distance


def fid_matrix(features: list[np.ndarray]) -> np.ndarray:
    """Pairwise FID between feature sets (all the same size); symmetric, zero diagonal."""
    n = len(features)
    sizes = {len(f) for f in features}
    if len(sizes) != 1:
        raise ValueError(f"FID compares equal sample counts; got sizes {sorted(sizes)}")
    stats = [feature_stats(f) for f in features]
    m = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            m[i, j] = m[j, i] = frechet_distance(*stats[i], *stats[j])
    return m


def ratio(m: np.ndarray, labels: np.ndarray) -> tuple[float, float, float]:
    """(mean inter-label FID, mean intra-label FID, their ratio) over the off-diagonal pairs.
    With no two sets of one label (one seed) the intra-label FID and the ratio are NaN."""
    same = labels[:, None] == labels[None, :]
    off = ~np.eye(len(labels), dtype=bool)
    inter = m[off & ~same].mean() if (off & ~same).any() else np.nan
    if not (off & same).any():
        return float(inter), float("nan"), float("nan")
    intra = m[off & same].mean()
    return float(inter), float(intra), float(inter / intra) if intra > 0 else float("inf")


def permutation_test(matrices: list[np.ndarray], labels: np.ndarray, n_perm: int = 10000,
                     seed: int = 0) -> dict:
    """Observed mean ratio over numerals, its permutation p-value and the null's mean."""
    labels = np.asarray(labels)
    if np.bincount(np.unique(labels, return_inverse=True)[1]).min() < 2:
        raise ValueError("every user needs at least two sets (seeds) for an intra-user distance")
    observed = float(np.mean([ratio(m, labels)[2] for m in matrices]))
    rng = np.random.default_rng(seed)
    null = np.empty(n_perm)
    for t in range(n_perm):
        null[t] = np.mean([ratio(m, rng.permutation(labels))[2] for m in matrices])
    p = (1 + int((null >= observed).sum())) / (1 + n_perm)
    return {"ratio": observed, "p_value": p, "null_mean": float(null.mean()),
            "null_95": float(np.quantile(null, 0.95)), "permutations": n_perm}

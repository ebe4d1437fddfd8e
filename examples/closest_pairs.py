"""A pair-selection rule written outside the package (Algorithm 1, line 5): show the user the
pairs whose rewards, by the ensemble's mean, are closest, the pairs the model can least tell apart.

``closest(n, k, rng, member_scores)`` gets the number of images, the pairs wanted, the run's
random generator and the ensemble's rewards ``[E, n]``, and returns ``[k, 2]`` distinct indices.
"""
import numpy as np


def closest(n, k, rng, member_scores):
    mean = np.asarray(member_scores, np.float64).mean(0) + rng.uniform(0, 1e-9, n)  # random ties
    order = np.argsort(mean)  # neighbours in reward are the closest calls
    start = rng.integers(0, n - 2 * k + 1)  # a random stretch of the ranking, not always the worst
    pairs = order[start:start + 2 * k].reshape(k, 2)
    flip = rng.random(k) < 0.5  # which image is shown left
    pairs[flip] = pairs[flip, ::-1]
    return pairs

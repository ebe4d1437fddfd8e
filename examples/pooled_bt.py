"""A preference model written outside the package: Bradley-Terry (paper 000 eq. 1) over the
image's 7x7 average-pooled ink and its square, fitted to every answer by Newton's method, with
bootstrapped ensemble members for active pair selection.  It sees the images and the answers only.

It reuses the package's fitted linear Bradley-Terry learner and gives it its own features; any
object with the ``hitl.preference.PreferenceModel`` methods would do.
"""
import numpy as np

from hitl.preference import DescriptorPreferenceLearner

ENSEMBLE = 3


def pooled_ink(images, numerals):
    """``[M, 1, 28, 28]`` -> ``[M, 49]``: the ink of each 4x4 block."""
    x = np.asarray(images, np.float64).reshape(len(images), 7, 4, 7, 4)
    return x.mean((2, 4)).reshape(len(images), 49)


def factory(seeds, specs):
    """What Algorithm 2 calls to build H for a stack's preference runs."""
    return DescriptorPreferenceLearner(seeds, [s.numeral for s in specs], pooled_ink, ensemble=ENSEMBLE, l2=1e-2)

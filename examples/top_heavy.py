"""A rater's taste that none of the oracles' style axes has: where the ink lies.

``ink_on_top(images, numerals)`` scores each 28x28 image (white ink on black, in [0, 1]) by the
share of its ink in the top half, centred on an even split: a user with this taste prefers
numerals whose weight sits high (a large loop of a 9, the top of a 7).
"""
import numpy as np


def ink_on_top(images, numerals):
    x = np.asarray(images, np.float64).reshape(len(images), 28, 28)
    total = x.sum((1, 2)) + 1e-6
    return 4.0 * (x[:, :14].sum((1, 2)) / total - 0.5)  # -2 (all ink below) .. 2 (all above)

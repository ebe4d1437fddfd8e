"""Glyph images as the oracles read them: the input contract of the measurements and the users.

An image is MNIST-style, as W(.) makes it: ``[B, 1, 28, 28]`` or ``[B, 28, 28]`` (one image may
be ``[28, 28]``), white ink on black, values in ``[0, 1]``; each shows one numeral, 0-9.
"""
from __future__ import annotations

import numpy as np


def as_images(images) -> np.ndarray:
    """Validate a batch of glyph images and return it as float32 ``[B, 28, 28]``."""
    x = np.asarray(images, dtype=np.float32)
    if x.ndim == 2:
        x = x[None]
    if x.ndim == 4 and x.shape[1] == 1:
        x = x[:, 0]
    if x.ndim != 3 or x.shape[1:] != (28, 28):
        raise ValueError(f"images must be [B, 1, 28, 28] or [B, 28, 28]; got shape {np.shape(images)}")
    if not np.isfinite(x).all():
        raise ValueError("images contain NaN or infinite values")
    return np.ascontiguousarray(x)


def as_numerals(numerals, n: int) -> np.ndarray:
    """One numeral (0-9) per image: an int broadcast to ``n``, or a length-``n`` sequence."""
    a = np.asarray(numerals)
    if a.ndim == 0:
        a = np.full(n, int(a))
    a = a.astype(np.int64)
    if a.shape != (n,):
        raise ValueError(f"need one numeral per image ({n}); got shape {a.shape}")
    if a.size and (a.min() < 0 or a.max() > 9):
        raise ValueError(f"numerals must lie in 0..9; got {a.min()}..{a.max()}")
    return a

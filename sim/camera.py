"""The camera pipeline W(.) of paper 000 (section III-D; DESIGN decision 3).

A capture of the board (intensity in [0, 1]: white board, dark ink) becomes an MNIST-style
image: invert to white ink on black, binarise to find the written glyph, crop its bounding
box, fit the longer side into a ``box x box`` square (20x20 for MNIST) by exact area
averaging (a separable box filter, so no aliasing when shrinking), and place it in the
``size x size`` field (28x28) so that its centre of mass lies at ``com_target``.

MNIST puts the centre of mass at pixel (14, 14) in index coordinates; the shipped 5,000 digits
measure (13.99, 14.00).  Area averaging preserves the centre of mass, so it is computed on the
board and mapped: one resampling pass, no second translation.  Both writers, fast and arm, go
through this one kernel (``w_core``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class Camera:
    threshold: float = 0.5  # binarisation threshold on inverted intensity (ink darkness)
    floor: float = 0.1  # ink darkness below this is board, not ink (camera noise, shading)
    box: int = 20  # the glyph's longer side is fitted to box pixels (MNIST: 20)
    size: int = 28  # output field (MNIST: 28)
    com_target: float = 14.0  # centre of mass, index coordinates (MNIST: 14)

    def __post_init__(self):
        if not 0 < self.floor < self.threshold < 1:
            raise ValueError(f"Camera needs 0 < floor < threshold < 1; got {self.floor}, {self.threshold}")
        if not 0 < self.box <= self.size:
            raise ValueError(f"Camera needs 0 < box <= size; got box={self.box}, size={self.size}")

    @property
    def params(self) -> tuple[float, float, float, float]:
        return float(self.threshold), float(self.floor), float(self.box), float(self.com_target)

    def __call__(self, captures: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """W(.): captures ``[B, H, W]`` (1 = white board) -> images ``[B, 1, size, size]`` and an
        ``empty`` mask ``[B]`` (no ink found; the image is all zeros)."""
        captures = np.asarray(captures, dtype=np.float32)
        if captures.ndim == 2:
            captures = captures[None]
        if captures.ndim != 3:
            raise ValueError(f"captures must have shape [B, H, W]; got {captures.shape}")
        out = np.zeros((captures.shape[0], 1, self.size, self.size), dtype=np.float32)
        empty = np.zeros(captures.shape[0], dtype=np.bool_)
        _w_captures(np.ascontiguousarray(captures), out, empty, *self.params)
        return out, empty


def ink_to_capture(ink: np.ndarray) -> np.ndarray:
    """What an ideal camera sees of a board with ink coverage ``ink``: dark ink on white."""
    return 1.0 - ink


@numba.njit(cache=True, nogil=True)
def _box_weights(lo, inv_s, n, first, last, start, w):
    """Banded box-filter weights: output cell [i, i+1] maps to board [lo + i inv_s, + inv_s];
    ``w[i, q]`` is its overlap with board cell ``start[i] + q`` (within [first, last]) divided
    by the footprint width.  Returns the range of output cells that receive any weight."""
    i_lo = n
    i_hi = -1
    band = w.shape[1]
    for i in range(n):
        a = lo + i * inv_s
        b = a + inv_s
        k0 = max(int(np.floor(a)), first)
        start[i] = k0
        for q in range(band):
            k = k0 + q
            o = min(b, k + 1.0) - max(a, float(k)) if k <= last else 0.0
            if o > 0.0:
                w[i, q] = o / inv_s
                if i < i_lo:
                    i_lo = i
                i_hi = i
            else:
                w[i, q] = 0.0
    return i_lo, i_hi


@numba.njit(cache=True, nogil=True)
def w_core(ink, out, threshold, floor, box, com_target, y_lo, y_hi, x_lo, x_hi):
    """W(.) on an ink image (white ink on black, any resolution) -> ``out`` (size x size).
    Only rows y_lo..y_hi and columns x_lo..x_hi hold ink (the whole image for a camera
    capture).  ``ink`` is cleaned in place (values below ``floor`` set to 0).  Returns False
    if no ink is found."""
    h, w = ink.shape
    rmin, rmax, cmin, cmax = h, -1, w, -1
    for y in range(max(y_lo, 0), min(y_hi, h - 1) + 1):
        for x in range(max(x_lo, 0), min(x_hi, w - 1) + 1):
            v = ink[y, x]
            if v < floor:
                ink[y, x] = 0.0
                continue
            if v > 1.0:
                ink[y, x] = 1.0
                v = 1.0
            if v > threshold:  # binarise to find the glyph
                if y < rmin:
                    rmin = y
                if y > rmax:
                    rmax = y
                if x < cmin:
                    cmin = x
                if x > cmax:
                    cmax = x
    out[:, :] = 0.0
    if rmax < 0:
        return False
    # the glyph: ink inside the binarised bounding box; its mass and centre of mass
    tot = 0.0
    my = 0.0
    mx = 0.0
    for y in range(rmin, rmax + 1):
        for x in range(cmin, cmax + 1):
            v = ink[y, x]
            tot += v
            my += v * (y + 0.5)
            mx += v * (x + 0.5)
    my /= tot
    mx /= tot
    bh = rmax - rmin + 1
    bw = cmax - cmin + 1
    s = box / max(bh, bw)  # output pixels per board pixel: the longer side -> box
    inv_s = 1.0 / s
    n = out.shape[0]
    # output cell i covers board [y0 + i inv_s, y0 + (i + 1) inv_s]; y0 puts the centre of mass
    # on the centre of pixel com_target: (my - y0) * s = com_target + 0.5
    y0 = my - (com_target + 0.5) * inv_s
    x0 = mx - (com_target + 0.5) * inv_s
    band = int(np.ceil(inv_s)) + 1
    sy = np.empty(n, dtype=np.int64)
    sx = np.empty(n, dtype=np.int64)
    wy = np.empty((n, band), dtype=np.float32)
    wx = np.empty((n, band), dtype=np.float32)
    i_lo, i_hi = _box_weights(y0, inv_s, n, rmin, rmax, sy, wy)
    j_lo, j_hi = _box_weights(x0, inv_s, n, cmin, cmax, sx, wx)
    if i_hi < 0 or j_hi < 0:
        return False
    tmp = np.zeros((bh, n), dtype=np.float32)  # columns first (the filter is separable)
    for k in range(bh):
        row = rmin + k
        for j in range(j_lo, j_hi + 1):
            acc = 0.0
            for q in range(band):
                wv = wx[j, q]
                if wv > 0.0:
                    acc += wv * ink[row, sx[j] + q]
            tmp[k, j] = acc
    peak = 0.0
    for i in range(i_lo, i_hi + 1):
        for j in range(j_lo, j_hi + 1):
            acc = 0.0
            for q in range(band):
                wv = wy[i, q]
                if wv > 0.0:
                    acc += wv * tmp[sy[i] + q - rmin, j]
            out[i, j] = acc
            if acc > peak:
                peak = acc
    if peak <= 0.0:
        return False
    for i in range(i_lo, i_hi + 1):  # MNIST-like contrast: the darkest stroke pixel is 1
        for j in range(j_lo, j_hi + 1):
            out[i, j] = min(out[i, j] / peak, 1.0)
    return True


@numba.njit(cache=True, nogil=True)
def _w_captures(caps, out, empty, threshold, floor, box, com_target):
    ink = np.empty(caps.shape[1:], dtype=np.float32)
    for b in range(caps.shape[0]):
        for y in range(caps.shape[1]):
            for x in range(caps.shape[2]):
                ink[y, x] = 1.0 - caps[b, y, x]  # invert: white ink on black
        if not w_core(ink, out[b, 0], threshold, floor, box, com_target, 0, ink.shape[0] - 1,
                      0, ink.shape[1] - 1):
            out[b, 0, :, :] = 0.0
            empty[b] = True

"""The skeleton of a written glyph: the line a person's eye follows, one pixel wide.

The skeleton measurements of :mod:`oracles.style` read a copy of the 28x28 glyph upsampled
twice (56x56, bilinear, thresholded at half the glyph's peak) and its Guo-Hall skeleton, with
the spur that thick strokes leave at an acute corner pruned.  The numba kernels here make it:
:func:`skeletonise` (binarise, thin, prune) on preallocated buffers, for the measurement
kernels (:mod:`oracles.measure_kernels`); :func:`skeleton` for one image, for inspection and
for the printed templates (:mod:`oracles.hershey`).

numba's on-disk cache (``cache=True``) checks only the file that defines a function: after
editing a kernel here, touch ``oracles/measure_kernels.py`` (or clear ``oracles/__pycache__``)
so that its kernels, which call these, recompile.
"""
from __future__ import annotations

import numba
import numpy as np

from oracles.images import as_images

UP = 2  # the skeleton measurements work on a 2x upsampled copy
SIZE = 28 * UP
SPUR = 4 * UP  # a junction's shortest branch is pruned if it is shorter than this (px at 2x)

# The kernels work inside the bounding box ``box = (y0, y1, x0, x1)`` (inclusive) of the
# binarised glyph, which always keeps a one-pixel zero border of the 56x56 field, and on the
# list of skeleton pixels ``pts[:n]``.

@numba.njit(cache=True, nogil=True)
def _binarise_up(img, out, box):
    """Bilinear 2x upsampling of a 28x28 glyph, thresholded at half its peak -> uint8 56x56
    with a zero border.  Writes the glyph's bounding box to ``box``; False if no ink."""
    out[:, :] = 0
    peak = 0.0
    iy0, iy1, ix0, ix1 = 28, -1, 28, -1
    for y in range(28):
        for x in range(28):
            v = img[y, x]
            if v > 0.0:
                iy0 = min(iy0, y)
                iy1 = max(iy1, y)
                ix0 = min(ix0, x)
                ix1 = max(ix1, x)
                if v > peak:
                    peak = v
    if peak <= 0.0:
        return False
    thr = 0.5 * peak
    by0, by1, bx0, bx1 = SIZE, -1, SIZE, -1
    for Y in range(max(UP * iy0 - 1, 1), min(UP * iy1 + UP + 1, SIZE - 1)):
        v = (Y + 0.5) / UP - 0.5
        y0 = int(np.floor(v))
        fy = v - y0
        y1 = min(y0 + 1, 27)
        y0 = max(y0, 0)
        for X in range(max(UP * ix0 - 1, 1), min(UP * ix1 + UP + 1, SIZE - 1)):
            u = (X + 0.5) / UP - 0.5
            x0 = int(np.floor(u))
            fx = u - x0
            x1 = min(x0 + 1, 27)
            x0 = max(x0, 0)
            val = ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x1])
                   + fy * ((1 - fx) * img[y1, x0] + fx * img[y1, x1]))
            if val >= thr:
                out[Y, X] = 1
                by0 = min(by0, Y)
                by1 = max(by1, Y)
                bx0 = min(bx0, X)
                bx1 = max(bx1, X)
    if by1 < 0:
        return False
    box[0], box[1], box[2], box[3] = by0, by1, bx0, bx1
    return True


@numba.njit(cache=True, nogil=True)
def _neighbours(b, y, x):
    """P2..P9 clockwise from north (the thinning literature's order)."""
    return (b[y - 1, x], b[y - 1, x + 1], b[y, x + 1], b[y + 1, x + 1],
            b[y + 1, x], b[y + 1, x - 1], b[y, x - 1], b[y - 1, x - 1])


@numba.njit(cache=True, nogil=True)
def crossings(b, y, x):
    """Number of 0 -> 1 transitions around the 8-neighbourhood, and the neighbour count."""
    p = _neighbours(b, y, x)
    a = 0
    s = 0
    for k in range(8):
        s += p[k]
        if p[k] == 0 and p[(k + 1) % 8] == 1:
            a += 1
    return a, s


@numba.njit(cache=True, nogil=True)
def _thin(b, box, mark):
    """Guo-Hall thinning in place (binary uint8 with a zero border) to an 8-connected skeleton
    one pixel wide.  (Zhang-Suen, the better known algorithm, erases 45-degree strokes, which
    a brush polyline often draws.)"""
    changed = True
    while changed:
        changed = False
        for step in range(2):
            nm = 0
            for y in range(box[0], box[1] + 1):
                for x in range(box[2], box[3] + 1):
                    if b[y, x] == 0:
                        continue
                    p2, p3, p4, p5, p6, p7, p8, p9 = _neighbours(b, y, x)
                    c = ((p2 == 0 and (p3 or p4)) + (p4 == 0 and (p5 or p6))
                         + (p6 == 0 and (p7 or p8)) + (p8 == 0 and (p9 or p2)))
                    if c != 1:
                        continue
                    n1 = (p9 or p2) + (p3 or p4) + (p5 or p6) + (p7 or p8)
                    n2 = (p2 or p3) + (p4 or p5) + (p6 or p7) + (p8 or p9)
                    n = min(n1, n2)
                    if n < 2 or n > 3:
                        continue
                    if step == 0:
                        m = (p6 or p7 or p9 == 0) and p8
                    else:
                        m = (p2 or p3 or p5 == 0) and p4
                    if m:
                        continue
                    mark[nm, 0] = y
                    mark[nm, 1] = x
                    nm += 1
            for k in range(nm):
                b[mark[k, 0], mark[k, 1]] = 0
            if nm > 0:
                changed = True


@numba.njit(cache=True, nogil=True)
def _points(skel, box, pts):
    """List the skeleton's pixels into ``pts``; returns their number."""
    n = 0
    for y in range(box[0], box[1] + 1):
        for x in range(box[2], box[3] + 1):
            if skel[y, x]:
                pts[n, 0] = y
                pts[n, 1] = x
                n += 1
    return n


_STEPS = np.array([(-1, 0), (0, 1), (1, 0), (0, -1), (-1, 1), (1, 1), (1, -1), (-1, -1)], np.int64)


@numba.njit(cache=True, nogil=True)
def _branch(skel, y, x, length, path):
    """Walk from the line end (y, x) along the skeleton.  Returns the number of branch pixels
    (stored in ``path``) before a junction is reached, and the junction; or -1 when the walk
    ends elsewhere or runs longer than ``length``."""
    k = 0
    cy, cx = y, x
    while True:
        a, _ = crossings(skel, cy, cx)
        if a >= 3 and k > 0:
            return k, cy, cx
        if k >= length:
            return -1, 0, 0
        path[k, 0] = cy
        path[k, 1] = cx
        k += 1
        ny, nx = -1, -1
        for j in range(8):  # 4-neighbours first, so staircases are walked along
            yy = cy + _STEPS[j, 0]
            xx = cx + _STEPS[j, 1]
            if skel[yy, xx] == 0:
                continue
            seen = False
            for q in range(max(0, k - 3), k):
                if path[q, 0] == yy and path[q, 1] == xx:
                    seen = True
            if not seen:
                ny, nx = yy, xx
                break
        if ny < 0:
            return -1, 0, 0
        cy, cx = ny, nx


@numba.njit(cache=True, nogil=True)
def _prune(skel, box, length, pts, path, info):
    """Remove spurs: at each junction, the shortest branch that ends within ``length`` px (two
    rounds).  Thick strokes meeting at an acute corner leave such a spur along the corner's
    bisector; removing it restores the corner.  Only the shortest branch of a junction goes,
    so a short real stroke beside the spur (the flag of a "1") stays."""
    for _ in range(2):
        n = _points(skel, box, pts)
        m = 0
        for k in range(n):  # line ends and the junctions their branches reach
            y, x = pts[k, 0], pts[k, 1]
            a, s = crossings(skel, y, x)
            if a == 1:
                steps, jy, jx = _branch(skel, y, x, length, path)
                if steps > 0:
                    info[m, 0], info[m, 1], info[m, 2], info[m, 3], info[m, 4] = y, x, steps, jy, jx
                    m += 1
        removed = 0
        for i in range(m):
            shortest = True
            for j in range(m):
                if j != i and info[j, 3] == info[i, 3] and info[j, 4] == info[i, 4]:
                    if info[j, 2] < info[i, 2] or (info[j, 2] == info[i, 2] and j < i):
                        shortest = False
            if shortest:
                steps, _, _ = _branch(skel, info[i, 0], info[i, 1], length, path)
                for q in range(max(steps, 0)):
                    skel[path[q, 0], path[q, 1]] = 0
                removed += 1
        if removed == 0:
            break


@numba.njit(cache=True, nogil=True)
def skeletonise(img, bin_, skel, box, pts, tmp, info):
    """Binarise, thin and prune one glyph; returns the number of skeleton pixels (0: no ink)."""
    if not _binarise_up(img, bin_, box):
        return 0
    skel[:, :] = bin_
    _thin(skel, box, tmp)
    _prune(skel, box, SPUR, pts, tmp, info)
    return _points(skel, box, pts)


def skeleton(image) -> np.ndarray:
    """The pruned Guo-Hall skeleton of one glyph on the 56x56 field (uint8), for inspection."""
    x = as_images(image)[0]
    bin_, skel = np.zeros((SIZE, SIZE), np.uint8), np.zeros((SIZE, SIZE), np.uint8)
    pts = np.zeros((SIZE * SIZE, 2), np.int64)
    skeletonise(x, bin_, skel, np.zeros(4, np.int64), pts, np.zeros_like(pts),
                np.zeros((SIZE * SIZE, 5), np.int64))
    return skel

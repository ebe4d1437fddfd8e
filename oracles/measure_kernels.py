"""The numba kernels behind the skeleton measurements of :mod:`oracles.style`.

:func:`skeleton_measures` reads, for each glyph of a batch, its binarised 56x56 copy and pruned
skeleton (:mod:`oracles.skeleton`): sharpness from the skeleton's local turning on a ring,
thickness and contrast from the stroke width along the skeleton, roundness from the convex hull
of the ink, and the chamfer distance to the printed templates (:mod:`oracles.hershey`) behind
print-likeness.  Skeleton pixels near a junction (crossing strokes) count for neither
sharpness nor stroke width.  The definitions are in :mod:`oracles.style`'s table.
"""
from __future__ import annotations

import numba
import numpy as np

from oracles.skeleton import SIZE, UP, crossings, skeletonise

RING = 2.5 * UP  # radius (px at 2x) of the ring on which the skeleton's local turning is read
CHORD_TOL = 1.0  # ring half-width (px at 2x)
MIN_GAP = 0.6  # rad: ring hits closer than this in direction belong to one arm
TURN_NOISE = 0.25  # rad: local turning of a digitised straight line, ignored


def _offsets(r_lo: float, r_hi: float) -> np.ndarray:
    """Integer offsets (dy, dx) with r_lo <= |d| <= r_hi, nearest first."""
    r = int(np.ceil(r_hi))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    d = np.hypot(dy, dx)
    keep = (d >= r_lo) & (d <= r_hi)
    order = np.argsort(d[keep], kind="stable")
    return np.stack([dy[keep][order], dx[keep][order]], 1).astype(np.int64)


_RING = _offsets(RING - CHORD_TOL, RING + CHORD_TOL)
_RING_ANG = np.arctan2(_RING[:, 0], _RING[:, 1]).astype(np.float64)  # direction of each offset
_DISC = _offsets(0.0, RING + CHORD_TOL)  # exclusion around ends and junctions
_NEAR = _offsets(0.0, 14.0 * UP)  # nearest-pixel searches, nearest first


@numba.njit(cache=True, nogil=True)
def _nearest(mask, y, x, near, want):
    """Distance (px) from (y, x) to the nearest pixel with ``mask == want`` (capped)."""
    h, w = mask.shape
    for k in range(near.shape[0]):
        yy = y + near[k, 0]
        xx = x + near[k, 1]
        if yy < 0 or yy >= h or xx < 0 or xx >= w:
            if want == 0:  # outside the field is background
                return np.sqrt(near[k, 0] ** 2 + near[k, 1] ** 2)
            continue
        if mask[yy, xx] == want:
            return np.sqrt(near[k, 0] ** 2 + near[k, 1] ** 2)
    return np.sqrt(near[-1, 0] ** 2 + near[-1, 1] ** 2)


@numba.njit(cache=True, nogil=True)
def _exclusion(skel, pts, n, disc, excl):
    """Mark the pixels within the ring's reach of a junction, where crossing strokes make
    turning and width meaningless; returns the number of skeleton pixels left unmarked.
    ``excl`` must start cleared.  (Line ends need no exclusion: a ring near an end finds one
    arm only, and the pixel is skipped.)"""
    h, w = skel.shape
    for k in range(n):
        y, x = pts[k, 0], pts[k, 1]
        a, _ = crossings(skel, y, x)
        if a >= 3:
            for j in range(disc.shape[0]):
                yy = y + disc[j, 0]
                xx = x + disc[j, 1]
                if 0 <= yy < h and 0 <= xx < w:
                    excl[yy, xx] = 1
    free = 0
    for k in range(n):
        if not excl[pts[k, 0], pts[k, 1]]:
            free += 1
    return free


@numba.njit(cache=True, nogil=True)
def _stroke_width(bin_, pts, n, near, excl, free):
    """Mean and coefficient of variation of the local stroke width (px at 2x) along the
    skeleton: width = 2 * (distance from a skeleton pixel to the nearest background pixel
    centre) - 1, so a one-pixel line is one pixel wide.  Pixels near junctions (``excl``),
    where crossing strokes merge into a blob, do not count unless nothing else is left."""
    s1 = 0.0
    s2 = 0.0
    m = 0
    for k in range(n):
        y, x = pts[k, 0], pts[k, 1]
        if free > 0 and excl[y, x]:
            continue
        wd = 2.0 * _nearest(bin_, y, x, near, 0) - 1.0
        s1 += wd
        s2 += wd * wd
        m += 1
    if m == 0:
        return np.nan, np.nan
    mean = s1 / m
    return mean, np.sqrt(max(s2 / m - mean * mean, 0.0)) / mean


@numba.njit(cache=True, nogil=True)
def _turning(skel, y, x, ring, ring_ang, ang):
    """Local turning angle (rad) of the skeleton at (y, x), or -1 where it has no two arms.

    The skeleton pixels on a ring around (y, x) are grouped by direction: the two widest
    angular gaps between them separate the two arms through the pixel.  The turning is pi
    minus the angle between the arms' mean directions (0 on a straight line)."""
    h, w = skel.shape
    n = 0
    for k in range(ring.shape[0]):
        yy = y + ring[k, 0]
        xx = x + ring[k, 1]
        if 0 <= yy < h and 0 <= xx < w and skel[yy, xx]:
            ang[n] = ring_ang[k]
            n += 1
    if n < 2:
        return -1.0
    a = np.sort(ang[:n])
    g1, i1, g2, i2 = -1.0, -1, -1.0, -1  # the two widest gaps, circularly
    for i in range(n):
        gap = (a[i + 1] - a[i]) if i < n - 1 else (a[0] + 2 * np.pi - a[n - 1])
        if gap > g1:
            g2, i2 = g1, i1
            g1, i1 = gap, i
        elif gap > g2:
            g2, i2 = gap, i
    if g2 < MIN_GAP:  # all hits in one direction: a line end
        return -1.0
    lo = min(i1, i2)
    hi = max(i1, i2)
    ax, ay, bx, by = 0.0, 0.0, 0.0, 0.0
    for i in range(n):
        if lo < i <= hi:
            ax += np.cos(a[i])
            ay += np.sin(a[i])
        else:
            bx += np.cos(a[i])
            by += np.sin(a[i])
    na = np.sqrt(ax * ax + ay * ay)
    nb = np.sqrt(bx * bx + by * by)
    if na == 0.0 or nb == 0.0:
        return -1.0
    c = min(1.0, max(-1.0, (ax * bx + ay * by) / (na * nb)))
    return np.pi - np.arccos(c)


@numba.njit(cache=True, nogil=True)
def _sharpness(skel, pts, n, ring, ring_ang, excl, ang):
    """Turning-weighted mean local turning of the skeleton above the digitisation noise, / pi.

    With ``t = max(turning - TURN_NOISE, 0)`` at every skeleton pixel away from line ends and
    junctions (``excl``): ``sum(t^2) / sum(t) / pi``, the turning at which the line typically
    turns.  High when the turning is concentrated in corners, low when it is spread over
    curves; 0 for a straight line."""
    num = 0.0
    den = 0.0
    for k in range(n):
        y, x = pts[k, 0], pts[k, 1]
        if excl[y, x]:
            continue
        t = _turning(skel, y, x, ring, ring_ang, ang) - TURN_NOISE
        if t > 0.0:
            num += t * t
            den += t
    if den <= 0.0:
        return 0.0
    return num / den / np.pi


@numba.njit(cache=True, nogil=True)
def _hull_roundness(bin_, box, hx, hy, px, py):
    """Isoperimetric quotient ``4 pi A / P^2`` of the convex hull of the ink's pixel squares."""
    n = 0
    for x in range(box[2], box[3] + 1):  # per column, the top and bottom pixel's corners
        top = -1
        bot = -1
        for y in range(box[0], box[1] + 1):
            if bin_[y, x]:
                if top < 0:
                    top = y
                bot = y
        if top < 0:
            continue
        for cx in (x, x + 1):
            px[n] = cx
            py[n] = bot + 1
            n += 1
            px[n] = cx
            py[n] = top
            n += 1
    if n < 3:
        return np.nan
    # Andrew's monotone chain; points come ordered by x, and within a column by falling y
    k = 0
    for i in range(n):
        while k >= 2 and ((hx[k - 1] - hx[k - 2]) * (py[i] - hy[k - 2])
                          - (hy[k - 1] - hy[k - 2]) * (px[i] - hx[k - 2])) <= 0:
            k -= 1
        hx[k] = px[i]
        hy[k] = py[i]
        k += 1
    lower = k + 1
    for i in range(n - 2, -1, -1):
        while k >= lower and ((hx[k - 1] - hx[k - 2]) * (py[i] - hy[k - 2])
                              - (hy[k - 1] - hy[k - 2]) * (px[i] - hx[k - 2])) <= 0:
            k -= 1
        hx[k] = px[i]
        hy[k] = py[i]
        k += 1
    area = 0.0
    perim = 0.0
    for i in range(k - 1):
        area += hx[i] * hy[i + 1] - hx[i + 1] * hy[i]
        perim += np.sqrt((hx[i + 1] - hx[i]) ** 2 + (hy[i + 1] - hy[i]) ** 2)
    if perim <= 0.0:
        return np.nan
    return 4.0 * np.pi * (abs(area) / 2.0) / (perim * perim)


@numba.njit(cache=True, nogil=True)
def _chamfer(skel, pts, n, tpl_dt, tpl_pts, tpl_n, near):
    """Smallest symmetric chamfer distance (px at 2x) between the skeleton and the templates:
    the mean of (mean distance from the glyph's skeleton to a template's, read from the
    template's distance map) and (from the template's skeleton to the glyph's, by search)."""
    best = np.inf
    if n == 0:
        return np.nan
    for t in range(tpl_dt.shape[0]):
        s = 0.0
        for k in range(n):
            s += tpl_dt[t, pts[k, 0], pts[k, 1]]
        d1 = s / n
        s = 0.0
        for k in range(tpl_n[t]):
            s += _nearest(skel, tpl_pts[t, k, 0], tpl_pts[t, k, 1], near, 1)
        d2 = s / max(tpl_n[t], 1)
        best = min(best, 0.5 * (d1 + d2))
    return best


@numba.njit(cache=True, nogil=True)
def _measure_batch(x, numerals, tpl_dt, tpl_pts, tpl_n, ring, ring_ang, disc, near, out):
    """Skeleton measurements for every image: out[:, 0..4] = sharpness, chamfer distance (px),
    thickness (px), contrast, roundness (NaN for an empty image)."""
    bin_ = np.zeros((SIZE, SIZE), dtype=np.uint8)
    skel = np.zeros((SIZE, SIZE), dtype=np.uint8)
    excl = np.zeros((SIZE, SIZE), dtype=np.uint8)
    pts = np.zeros((SIZE * SIZE, 2), dtype=np.int64)
    tmp = np.zeros((SIZE * SIZE, 2), dtype=np.int64)
    info = np.zeros((SIZE * SIZE, 5), dtype=np.int64)
    box = np.zeros(4, dtype=np.int64)
    ang = np.empty(ring.shape[0], dtype=np.float64)
    hx = np.empty(4 * SIZE + 1)
    hy = np.empty(4 * SIZE + 1)
    px = np.empty(4 * SIZE)
    py = np.empty(4 * SIZE)
    for b in range(x.shape[0]):
        n = skeletonise(x[b], bin_, skel, box, pts, tmp, info)
        if n == 0:
            out[b, :] = np.nan
            continue
        excl[:, :] = 0
        free = _exclusion(skel, pts, n, disc, excl)
        out[b, 0] = _sharpness(skel, pts, n, ring, ring_ang, excl, ang)
        if tpl_dt.shape[0] > 0:
            nm = numerals[b]
            out[b, 1] = _chamfer(skel, pts, n, tpl_dt[nm], tpl_pts[nm], tpl_n[nm], near) / UP
        else:
            out[b, 1] = np.nan
        mean, cv = _stroke_width(bin_, pts, n, near, excl, free)
        out[b, 2] = mean / UP
        out[b, 3] = cv
        out[b, 4] = _hull_roundness(bin_, box, hx, hy, px, py)


def skeleton_measures(x: np.ndarray, numerals: np.ndarray, templates=None) -> np.ndarray:
    """``[B, 5]`` float64 of float32 glyphs ``x [B, 28, 28]``: sharpness, chamfer distance (px)
    to the numeral's templates ``(distance maps, pixel lists, pixel counts)`` (NaN without
    templates), thickness (px), contrast, roundness; NaN for an empty image."""
    if templates is None:
        templates = (np.zeros((0, 0, SIZE, SIZE)), np.zeros((0, 0, 1, 2), np.int64), np.zeros((0, 0), np.int64))
    out = np.empty((len(x), 5), np.float64)
    _measure_batch(x, numerals, *templates, _RING, _RING_ANG, _DISC, _NEAR, out)
    return out

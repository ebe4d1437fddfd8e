"""Style measurements of written numerals, from the image alone (DESIGN decision 7).

A person judging the robot's writing sees the board, never the trajectory, so every
measurement here reads an MNIST-style image (``[B, 1, 28, 28]`` or ``[B, 28, 28]``, white ink on
black, values in ``[0, 1]``, as W(.) makes them).  Each returns one float64 per image; the last
column gives the 1st-99th percentiles over the 5,000 MNIST digits:

==================  ===========================================================  =========  ==========
measurement         what it measures                                             range      MNIST 1-99%
==================  ===========================================================  =========  ==========
``slant``           lean from second-order moments, ``atan(-mu_xy / mu_yy)``    (-90, 90)  -29 .. 38
                    in degrees: + leans right (italic), 0 upright, - left        deg
``sharpness``       angularity of the line: the turning-weighted mean local      [0, 1]     .01 .. .37
                    turning of the skeleton (read on a 2.5 px ring, above 0.25
                    rad of digitisation noise), divided by pi.  Corners score
                    high, curves low, a straight stroke 0
``print_likeness``  closeness to printed glyphs of the same numeral,            (0, 1]     .06 .. .57
                    ``exp(-d)`` with ``d`` the smallest symmetric chamfer
                    distance (px) between the glyph's skeleton and those of the
                    numeral in OpenCV's Hershey simplex, duplex, complex and
                    triplex fonts, each normalised by W(.)
``thickness``       mean stroke width (px of the 28x28 image) along the          [0, 28)    0.9 .. 4.3
                    skeleton, from the distance to the nearest background pixel  px
``contrast``        thick-thin contrast, the brush's signature: coefficient of   [0, inf)   .11 .. .47
                    variation (std / mean) of the local stroke width
``aspect``          deslanted width over height from moments,                    (0, inf)   .13 .. 1.3
                    ``sqrt((mu_xx - mu_xy^2 / mu_yy) / mu_yy)``: w/h for a
                    rectangle, sheared or not; small for a plain "1"
``roundness``       how nearly the outline fills a circle: isoperimetric         (0, 1]     .35 .. .96
                    quotient ``4 pi A / P^2`` of the convex hull (1 disc, pi/4
                    square, -> 0 line)
==================  ===========================================================  =========  ==========

Absolute size is not a measurement: W(.) fits every glyph's longer side to 20 px, so only the
aspect ratio survives.  ``slant`` and ``aspect`` read the grey image; the others read a copy
upsampled twice (56x56, bilinear, thresholded at half the glyph's peak) and its Guo-Hall
skeleton, with the spur that thick strokes leave at an acute corner pruned, which makes them
insensitive to the stroke's width where they should be.  Skeleton pixels near a junction
(crossing strokes) count for neither sharpness nor stroke width.  An empty image measures NaN.

Limits, measured: at 28x28 with 2-3 px strokes, sharpness tells a polyline from a smooth
curve through the same points when the corners turn by up to about 120 degrees; for acuter
zigzags (a "W") the interpolating curve must turn as sharply and the two score alike.

:func:`measure` computes all of them in one pass (about 11,000 images per CPU-second);
:func:`reference_stats` gives the per-numeral median and spread of each measurement on the
project's MNIST training digits, which oracle users use to state targets relative to ordinary
handwriting ("z" units).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

UP = 2  # the skeleton measurements work on a 2x upsampled copy
SIZE = 28 * UP
RING = 2.5 * UP  # radius (px at 2x) of the ring on which the skeleton's local turning is read
CHORD_TOL = 1.0  # ring half-width (px at 2x)
MIN_GAP = 0.6  # rad: ring hits closer than this in direction belong to one arm
TURN_NOISE = 0.25  # rad: local turning of a digitised straight line, ignored
SPUR = 4 * UP  # a junction's shortest branch is pruned if it is shorter than this (px at 2x)
HERSHEY_FONTS = ("SIMPLEX", "DUPLEX", "COMPLEX", "TRIPLEX")


@dataclass(frozen=True)
class Measurement:
    name: str
    unit: str
    low: float
    high: float
    doc: str


MEASUREMENTS: dict[str, Measurement] = {m.name: m for m in (
    Measurement("slant", "deg", -90.0, 90.0, "lean from second-order moments; + right (italic), - left"),
    Measurement("sharpness", "", 0.0, 1.0, "angularity: turning-weighted mean local turning of the skeleton / pi"),
    Measurement("print_likeness", "", 0.0, 1.0, "exp(-chamfer distance in px) to the closest Hershey-font glyph"),
    Measurement("thickness", "px", 0.0, 28.0, "mean stroke width along the skeleton"),
    Measurement("contrast", "", 0.0, np.inf, "coefficient of variation of the stroke width (thick-thin)"),
    Measurement("aspect", "", 0.0, np.inf, "deslanted width / height from moments"),
    Measurement("roundness", "", 0.0, 1.0, "isoperimetric quotient 4 pi A / P^2 of the convex hull"),
)}
NAMES = tuple(MEASUREMENTS)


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


# --------------------------------------------------------------------------- moments

def _moments(x: np.ndarray):
    """Central second moments of the grey image (mass-weighted), x to the right, y down."""
    m = x.sum((1, 2)).astype(np.float64)
    idx = np.arange(28, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        cx = (x.sum(1) @ idx) / m
        cy = (x.sum(2) @ idx) / m
        dx = idx[None, :] - cx[:, None]
        dy = idx[None, :] - cy[:, None]
        mxx = np.einsum("bx,byx->b", dx * dx, x) / m
        myy = np.einsum("by,byx->b", dy * dy, x) / m
        mxy = np.einsum("by,bx,byx->b", dy, dx, x) / m
    return mxx, myy, mxy


def slant(images) -> np.ndarray:
    """Slant in degrees, (-90, 90): ``atan(-mu_xy / mu_yy)``, + right-leaning.

    A shear ``x' = x + s (y_c - y)`` (top moved right by ``s`` per unit height) adds exactly
    ``s`` to ``-mu_xy / mu_yy``, and W(.)'s uniform fitting leaves the ratio unchanged."""
    mxx, myy, mxy = _moments(as_images(images))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.degrees(np.arctan(-mxy / myy))


def aspect(images) -> np.ndarray:
    """Deslanted width / height from moments, ``sqrt((mu_xx - mu_xy^2/mu_yy) / mu_yy)``."""
    mxx, myy, mxy = _moments(as_images(images))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.maximum(mxx - mxy * mxy / myy, 0.0) / myy)


# --------------------------------------------------------------------------- kernels
#
# The skeleton kernels work inside the bounding box ``box = (y0, y1, x0, x1)`` (inclusive) of
# the binarised glyph, which always keeps a one-pixel zero border of the 56x56 field, and on
# the list of skeleton pixels ``pts[:n]``.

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
def _crossings(b, y, x):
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
        a, _ = _crossings(skel, cy, cx)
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
            a, s = _crossings(skel, y, x)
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
        a, _ = _crossings(skel, y, x)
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
def _skeleton(img, bin_, skel, box, pts, tmp, info):
    """Binarise, thin and prune one glyph; returns the number of skeleton pixels (0: no ink)."""
    if not _binarise_up(img, bin_, box):
        return 0
    skel[:, :] = bin_
    _thin(skel, box, tmp)
    _prune(skel, box, SPUR, pts, tmp, info)
    return _points(skel, box, pts)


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
        n = _skeleton(x[b], bin_, skel, box, pts, tmp, info)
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


def skeleton(image) -> np.ndarray:
    """The pruned Guo-Hall skeleton of one glyph on the 56x56 field (uint8), for inspection."""
    x = as_images(image)[0]
    bin_, skel = np.zeros((SIZE, SIZE), np.uint8), np.zeros((SIZE, SIZE), np.uint8)
    pts = np.zeros((SIZE * SIZE, 2), np.int64)
    _skeleton(x, bin_, skel, np.zeros(4, np.int64), pts, np.zeros_like(pts),
              np.zeros((SIZE * SIZE, 5), np.int64))
    return skel


# --------------------------------------------------------------------------- printed glyphs

def hershey_glyph(numeral: int, font: str = "SIMPLEX", thickness: int = 8, scale: float = 4.0,
                  italic: bool = False) -> np.ndarray:
    """The numeral printed in an OpenCV Hershey font and normalised by W(.): ``[28, 28]``."""
    import cv2

    from sim.camera import Camera

    face = getattr(cv2, f"FONT_HERSHEY_{font}", None)
    if face is None:
        raise ValueError(f"unknown Hershey font {font!r}")
    if italic:
        face |= cv2.FONT_ITALIC
    board = np.zeros((240, 240), np.uint8)
    (tw, th), _ = cv2.getTextSize(str(numeral), face, scale, thickness)
    org = ((240 - tw) // 2, (240 + th) // 2)
    cv2.putText(board, str(numeral), org, face, scale, 255, thickness, cv2.LINE_AA)
    capture = 1.0 - board.astype(np.float32) / 255.0  # dark ink on a white board
    images, empty = Camera()(capture[None])
    if empty[0]:
        raise RuntimeError(f"Hershey font {font} rendered no ink for {numeral}")
    return images[0, 0]


@lru_cache(maxsize=1)
def _templates():
    """The Hershey glyphs of 0-9, their skeletons' Euclidean distance maps and pixel lists."""
    import cv2

    glyphs = np.stack([np.stack([hershey_glyph(n, f) for f in HERSHEY_FONTS]) for n in range(10)])
    n_t = len(HERSHEY_FONTS)
    dts = np.zeros((10, n_t, SIZE, SIZE), np.float64)
    skels = []
    for n in range(10):
        for t in range(n_t):
            sk = skeleton(glyphs[n, t])
            dts[n, t] = cv2.distanceTransform((1 - sk).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            skels.append(np.argwhere(sk))
    kmax = max(len(s) for s in skels)
    pts = np.zeros((10, n_t, kmax, 2), np.int64)
    cnt = np.zeros((10, n_t), np.int64)
    for i, s in enumerate(skels):
        pts[i // n_t, i % n_t, :len(s)] = s
        cnt[i // n_t, i % n_t] = len(s)
    return glyphs, dts, pts, cnt


def printed_glyphs() -> np.ndarray:
    """The Hershey templates of print-likeness, ``[10, n_fonts, 28, 28]``."""
    return _templates()[0].copy()


# --------------------------------------------------------------------------- the measurements

def measure(images, numerals=None) -> dict[str, np.ndarray]:
    """All measurements of a batch, ``{name: float64 [B]}`` (see the module's table).

    ``numerals`` (an int or one per image) names the numeral each image should show; it is
    needed only for ``print_likeness`` (NaN without it)."""
    x = as_images(images)
    b = len(x)
    if numerals is None:
        nums = np.zeros(b, np.int64)
        tpl = (np.zeros((0, 0, SIZE, SIZE)), np.zeros((0, 0, 1, 2), np.int64), np.zeros((0, 0), np.int64))
    else:
        nums = as_numerals(numerals, b)
        tpl = _templates()[1:]
    out = np.empty((b, 5), np.float64)
    _measure_batch(x, nums, *tpl, _RING, _RING_ANG, _DISC, _NEAR, out)
    mxx, myy, mxy = _moments(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        sl = np.degrees(np.arctan(-mxy / myy))
        asp = np.sqrt(np.maximum(mxx - mxy * mxy / myy, 0.0) / myy)
    return {
        "slant": sl,
        "sharpness": out[:, 0],
        "print_likeness": np.exp(-out[:, 1]),
        "thickness": out[:, 2],
        "contrast": out[:, 3],
        "aspect": asp,
        "roundness": out[:, 4],
    }


def sharpness(images) -> np.ndarray:
    """Angularity of the written line, [0, 1] (see :func:`_sharpness`)."""
    return measure(images)["sharpness"]


def print_likeness(images, numerals) -> np.ndarray:
    """Closeness to the numeral's printed (Hershey) glyphs, (0, 1]."""
    return measure(images, numerals)["print_likeness"]


def thickness(images) -> np.ndarray:
    """Mean stroke width in px of the 28x28 image."""
    return measure(images)["thickness"]


def contrast(images) -> np.ndarray:
    """Thick-thin contrast: coefficient of variation of the stroke width, >= 0."""
    return measure(images)["contrast"]


def roundness(images) -> np.ndarray:
    """Isoperimetric quotient of the convex hull, (0, 1]."""
    return measure(images)["roundness"]


@dataclass(frozen=True)
class ReferenceStats:
    """Per-numeral centre (median) and spread (IQR / 1.349, the normal's sigma) of every
    measurement on the MNIST training digits: ``centre[name][numeral]``."""

    centre: dict[str, np.ndarray]
    spread: dict[str, np.ndarray]

    def standardise(self, name: str, values, numerals) -> np.ndarray:
        """``(value - centre) / spread`` of the image's numeral: "z" units."""
        n = np.asarray(numerals)
        return (np.asarray(values, np.float64) - self.centre[name][n]) / self.spread[name][n]


@lru_cache(maxsize=1)
def reference_stats() -> ReferenceStats:
    """Measurement statistics of ordinary handwriting: the MNIST training split used by the
    oracles' legibility classifier (``stratified_split(mnist_5k(), 0.2, seed=0)[0]``)."""
    from sim.datasets import mnist_5k, stratified_split

    train = stratified_split(mnist_5k(), 0.2, seed=0)[0]
    m = measure(train.images, train.labels)
    centre, spread = {}, {}
    for name, v in m.items():
        c = np.zeros(10)
        s = np.zeros(10)
        for n in range(10):
            vn = v[train.labels == n]
            vn = vn[np.isfinite(vn)]
            q1, med, q3 = np.percentile(vn, [25, 50, 75])
            c[n] = med
            s[n] = max((q3 - q1) / 1.349, 1e-6)
        centre[name], spread[name] = c, s
    return ReferenceStats(centre, spread)


DESCRIPTOR_CLIP = 5.0  # z units; an empty image (NaN) reads as this far out on every measurement


def descriptors(images, numerals) -> np.ndarray:
    """``[B, 7]`` float64: every measurement in z units of the numeral's MNIST digits (the
    order of ``NAMES``), clipped to +-DESCRIPTOR_CLIP, NaN -> +DESCRIPTOR_CLIP.  The feature
    vector of a descriptor-based preference model (``hitl.preference.DescriptorPreferenceLearner``);
    it says what is measured, not what any user wants."""
    x = as_images(images)
    nums = as_numerals(numerals, len(x))
    m = measure(x, nums)
    ref = reference_stats()
    z = np.stack([ref.standardise(k, m[k], nums) for k in NAMES], 1)
    return np.clip(np.nan_to_num(z, nan=DESCRIPTOR_CLIP), -DESCRIPTOR_CLIP, DESCRIPTOR_CLIP)

"""Brush and ink: ink deposited along a pen-tip path (DESIGN decision 2, shared by both writers).

A path is a sequence of tip samples ``(x, y, e)`` in paper units, where ``e`` is the brush's
*effective pressure*: positive while the brush presses into the board, negative while it is
in the air (its height above the board, in pressure units).  Between two samples the tip moves
in a straight line and ``e`` changes linearly, so a segment from a lifted to a pressed sample is
inked only from the point where the brush touches down.  A waypoint with pressure 0 is lifted
by ``lift`` (DESIGN decision 1: pressure 0 lifts the pen).

The footprint is a disc whose radius grows linearly with pressure, ``r(e) = r0 + r1 * e``;
a segment deposits the tapered capsule swept by that disc, anti-aliased by exact pixel-centre
distance (coverage ``clamp(r - d + 1/2, 0, 1)`` in board pixels).  Ink saturates: overlapping
strokes take the maximum, not the sum.  The board raster is finer than 28x28
(``px_per_unit`` pixels per paper unit, with a margin so that no ink falls off the board).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class BrushModel:
    r0: float = 0.5  # footprint radius at the lightest touch (paper units)
    r1: float = 0.3  # radius gained per unit of pressure (paper units)
    lift: float = 1.0  # height of a lifted pen (pressure units); pressure 0 -> e = -lift
    px_per_unit: float = 1.5  # board raster resolution (1.5x the 28x28 frame, before margins)
    margin: float = 3.0  # paper units of board around the [0, 28] frame

    def __post_init__(self):
        for name in ("r0", "px_per_unit", "lift"):
            if not getattr(self, name) > 0:
                raise ValueError(f"BrushModel.{name} must be positive; got {getattr(self, name)}")
        if self.r1 < 0 or self.margin < 0:
            raise ValueError("BrushModel.r1 and BrushModel.margin must be non-negative")

    @property
    def board_px(self) -> int:
        return int(round((28.0 + 2 * self.margin) * self.px_per_unit))

    def radius(self, e):
        """Footprint radius (paper units) at effective pressure ``e > 0``."""
        return self.r0 + self.r1 * np.asarray(e)

    def effective_pressure(self, p: np.ndarray) -> np.ndarray:
        """Waypoint pressure ``p >= 0`` to effective pressure: ``p`` if pressing, ``-lift`` if 0."""
        return np.where(p > 0.0, p, -self.lift).astype(np.float32)

    def render(self, paths: np.ndarray) -> np.ndarray:
        """Ink coverage ``[B, H, W]`` in ``[0, 1]`` for tip paths ``[B, M, 3]`` of ``(x, y, e)``."""
        paths = np.ascontiguousarray(paths, dtype=np.float32)
        if paths.ndim != 3 or paths.shape[-1] != 3:
            raise ValueError(f"paths must have shape [B, M, 3]; got {paths.shape}")
        out = np.zeros((paths.shape[0], self.board_px, self.board_px), dtype=np.float32)
        _render_batch(paths, out, self.r0, self.r1, self.px_per_unit, self.margin)
        return out


@numba.njit(cache=True, nogil=True, fastmath=True)
def _stamp_segment(img, ax, ay, ra, bx, by, rb, touched):
    """Deposit the tapered capsule from (ax, ay, radius ra) to (bx, by, rb); pixel units.
    ``touched`` (y_lo, y_hi, x_lo, x_hi) grows to cover every pixel visited."""
    h, w = img.shape
    rmax = max(ra, rb) + 0.5
    y_lo = max(int(np.floor(min(ay, by) - rmax)), 0)
    y_hi = min(int(np.ceil(max(ay, by) + rmax)), h - 1)
    x_lo = max(int(np.floor(min(ax, bx) - rmax)), 0)
    x_hi = min(int(np.ceil(max(ax, bx) + rmax)), w - 1)
    if y_lo > y_hi or x_lo > x_hi:
        return
    touched[0] = min(touched[0], y_lo)
    touched[1] = max(touched[1], y_hi)
    touched[2] = min(touched[2], x_lo)
    touched[3] = max(touched[3], x_hi)
    dx = bx - ax
    dy = by - ay
    L2 = dx * dx + dy * dy
    inv = 1.0 / L2 if L2 > 1e-12 else 0.0
    L = np.sqrt(L2)
    for iy in range(y_lo, y_hi + 1):
        py = iy + 0.5
        # the capsule lies within the strip |cross| <= rmax * L around the infinite line:
        # narrow the row to that strip when the segment is not horizontal
        cx_lo = x_lo
        cx_hi = x_hi
        if abs(dy) > 1e-6 and L > 0:
            # cross((p - a), d) = (px - ax) * dy - (py - ay) * dx, |cross| <= rmax * L
            c0 = (py - ay) * dx
            x1 = ax - 0.5 + (c0 - rmax * L) / dy
            x2 = ax - 0.5 + (c0 + rmax * L) / dy
            if x1 > x2:
                x1, x2 = x2, x1
            cx_lo = max(x_lo, int(np.floor(x1)))
            cx_hi = min(x_hi, int(np.ceil(x2)))
        for ix in range(cx_lo, cx_hi + 1):
            px = ix + 0.5
            t = ((px - ax) * dx + (py - ay) * dy) * inv
            if t < 0.0:
                t = 0.0
            elif t > 1.0:
                t = 1.0
            qx = ax + t * dx - px
            qy = ay + t * dy - py
            d2 = qx * qx + qy * qy
            r = ra + t * (rb - ra)
            hi = r + 0.5
            if d2 >= hi * hi:
                continue  # outside the footprint and its anti-aliased rim
            lo = r - 0.5
            if lo > 0.0 and d2 <= lo * lo:
                c = 1.0
            else:
                c = hi - np.sqrt(d2)
                if c > 1.0:
                    c = 1.0
            if c > img[iy, ix]:
                img[iy, ix] = c


@numba.njit(cache=True, nogil=True)
def render_path(path, img, r0, r1, s, margin, touched):
    m = path.shape[0]
    if m == 1:
        if path[0, 2] > 0:
            x = (path[0, 0] + margin) * s
            y = (path[0, 1] + margin) * s
            r = (r0 + r1 * path[0, 2]) * s
            _stamp_segment(img, x, y, r, x, y, r, touched)
        return
    for k in range(m - 1):
        ea = path[k, 2]
        eb = path[k + 1, 2]
        if ea <= 0.0 and eb <= 0.0:
            continue  # the pen is in the air for the whole segment
        ax = path[k, 0]
        ay = path[k, 1]
        bx = path[k + 1, 0]
        by = path[k + 1, 1]
        if ea <= 0.0:  # touches down part-way: ink from the crossing point on
            t = ea / (ea - eb)
            ax = ax + t * (bx - ax)
            ay = ay + t * (by - ay)
            ea = 0.0
        elif eb <= 0.0:  # lifts off part-way
            t = ea / (ea - eb)
            bx = ax + t * (bx - ax)
            by = ay + t * (by - ay)
            eb = 0.0
        _stamp_segment(
            img,
            (ax + margin) * s, (ay + margin) * s, (r0 + r1 * ea) * s,
            (bx + margin) * s, (by + margin) * s, (r0 + r1 * eb) * s, touched,
        )


@numba.njit(cache=True, nogil=True)
def _render_batch(paths, out, r0, r1, s, margin):
    touched = np.empty(4, dtype=np.int64)
    for b in range(paths.shape[0]):
        render_path(paths[b], out[b], r0, r1, s, margin, touched)

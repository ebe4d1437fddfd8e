"""SVG centrelines: an SVG path ``d`` attribute to a polyline, its length, equal-arc resampling.

The parser uses nothing but the path syntax itself: move, line, cubic and quadratic Beziers,
absolute and relative, with their smooth variants and implicit repetition (all that KanjiVG's
stroke paths use; elliptical arcs are refused).
"""
from __future__ import annotations

import re

import numpy as np


class KanjiVGError(ValueError):
    """KanjiVG data that is missing or cannot be parsed."""


_TOKEN = re.compile(r"[MmLlHhVvCcSsQqTtAaZz]|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_ARITY = {"M": 2, "L": 2, "H": 1, "V": 1, "C": 6, "S": 4, "Q": 4, "T": 2, "A": 7, "Z": 0}


def _bezier(p0, p1, p2, p3, n):
    t = np.linspace(0.0, 1.0, n + 1)[1:, None]
    u = 1.0 - t
    return u ** 3 * p0 + 3 * u * u * t * p1 + 3 * u * t * t * p2 + t ** 3 * p3


def parse_path(d: str, samples_per_curve: int = 16) -> np.ndarray:
    """An SVG path ``d`` attribute -> polyline ``[M, 2]`` (float64, SVG units) through it.

    Supports M/m, L/l, H/h, V/v, C/c, S/s, Q/q, T/t and Z/z with implicit repetition (numbers
    after a command repeat it; pairs after a move are line-tos).  Curves are flattened into
    ``samples_per_curve`` segments.  Subpaths are joined in order (a stroke is one motion).
    Elliptical arcs (A) do not occur in KanjiVG and raise :class:`KanjiVGError`."""
    tokens = _TOKEN.findall(d)
    if not tokens or tokens[0] not in "Mm":
        raise KanjiVGError(f"SVG path must start with a move command: {d[:40]!r}")
    pts: list[np.ndarray] = []
    cur = np.zeros(2)
    start = np.zeros(2)
    last_ctrl = None  # (command kind 'C' or 'Q', reflected control point source)
    i = 0
    cmd = None
    while i < len(tokens):
        tok = tokens[i]
        if tok.isalpha():
            cmd = tok
            i += 1
            if cmd in "Zz":
                pts.append(start.copy())
                cur = start.copy()
                last_ctrl = None
                continue
        elif cmd is None:
            raise KanjiVGError(f"SVG path has numbers before any command: {d[:40]!r}")
        up = cmd.upper()
        if up == "A":
            raise KanjiVGError("elliptical arcs (A) are not supported in stroke paths")
        k = _ARITY[up]
        if i + k > len(tokens) or any(t.isalpha() for t in tokens[i:i + k]):
            raise KanjiVGError(f"SVG path command {cmd!r} is missing numbers: {d[:60]!r}")
        v = np.array([float(t) for t in tokens[i:i + k]])
        i += k
        rel = cmd.islower()
        base = cur if rel else np.zeros(2)
        if up == "M":
            cur = base + v
            start = cur.copy()
            pts.append(cur.copy())
            cmd = "l" if rel else "L"  # implicit line-tos after a move
            last_ctrl = None
        elif up == "L":
            cur = base + v
            pts.append(cur.copy())
            last_ctrl = None
        elif up == "H":
            cur = np.array([(cur[0] if rel else 0.0) + v[0], cur[1]])
            pts.append(cur.copy())
            last_ctrl = None
        elif up == "V":
            cur = np.array([cur[0], (cur[1] if rel else 0.0) + v[0]])
            pts.append(cur.copy())
            last_ctrl = None
        elif up in "CS":
            if up == "C":
                c1, c2, end = base + v[0:2], base + v[2:4], base + v[4:6]
            else:  # smooth: first control point reflects the previous cubic's second one
                c1 = 2 * cur - last_ctrl[1] if last_ctrl and last_ctrl[0] == "C" else cur.copy()
                c2, end = base + v[0:2], base + v[2:4]
            pts.extend(_bezier(cur, c1, c2, end, samples_per_curve))
            last_ctrl = ("C", c2)
            cur = end
        else:  # Q, T: quadratic Beziers, raised to cubic form
            if up == "Q":
                q, end = base + v[0:2], base + v[2:4]
            else:
                q = 2 * cur - last_ctrl[1] if last_ctrl and last_ctrl[0] == "Q" else cur.copy()
                end = base + v[0:2]
            c1 = cur + 2.0 / 3.0 * (q - cur)
            c2 = end + 2.0 / 3.0 * (q - end)
            pts.extend(_bezier(cur, c1, c2, end, samples_per_curve))
            last_ctrl = ("Q", q)
            cur = end
    return np.asarray(pts, dtype=np.float64)


def arc_length(poly: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())


def resample(poly: np.ndarray, n: int) -> np.ndarray:
    """``n`` points at equal arc length along a polyline ``[m, 2]`` (first and last points kept).
    Columns after the first two (e.g. a pressure) are carried along, interpolated at the same
    points; the arc length is that of (x, y)."""
    poly = np.asarray(poly, dtype=np.float64)
    seg = np.linalg.norm(np.diff(poly[:, :2], axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    poly, seg = poly[keep], seg[seg > 1e-9]
    if len(poly) < 2:
        return np.repeat(poly[:1], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, col) for col in poly.T], axis=1)

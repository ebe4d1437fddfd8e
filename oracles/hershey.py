"""Printed glyphs: the numerals in OpenCV's Hershey fonts, the templates of print-likeness.

Each numeral is printed in the simplex, duplex, complex and triplex fonts and normalised by
W(.) (:class:`sim.camera.Camera`) like any written glyph; :func:`templates` gives their
skeletons' distance maps and pixel lists on the 56x56 field of :mod:`oracles.skeleton`, which
``print_likeness`` (:mod:`oracles.style`) compares a glyph's skeleton with.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from oracles.skeleton import SIZE, skeleton

HERSHEY_FONTS = ("SIMPLEX", "DUPLEX", "COMPLEX", "TRIPLEX")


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
def templates():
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
    return templates()[0].copy()

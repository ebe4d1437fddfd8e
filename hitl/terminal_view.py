"""What a person sees of a pair comparison: the two numerals drawn in a terminal, and as a PNG.

Paper 000 showed its participants two written numerals in a window with four buttons (Fig. 4).
Here the window is the terminal: :func:`render_image` draws a numeral with Unicode half blocks
(``▀``: one character cell holds two square pixels, the upper one in the foreground grey, the
lower one in the background grey), in 24-bit or 256-colour greys, dark ink on a white board as
the camera sees it; a terminal without colour (``TERM=dumb``, ``NO_COLOR`` set, output not a
terminal) gets an ASCII ramp of the same size (:data:`RAMP`).  :func:`pair_image` is the pair as
one picture for an image viewer.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from hitl.feedback import Query, quantize

RAMP = " .:-=+*#%@"  # no-colour fallback: more ink, denser character
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
# xterm's 256-colour greys: 16 is black, 232..255 are 8, 18, ..., 238, 231 is white
_GREY256 = np.array([0] + [8 + 10 * i for i in range(24)] + [255])
_CODE256 = np.array([16] + [232 + i for i in range(24)] + [231])


def colour_mode(env=None, stream=None) -> str:
    """``"truecolor"``, ``"256"`` or ``"none"`` for this terminal (``NO_COLOR``: no-color.org)."""
    env = os.environ if env is None else env
    if env.get("NO_COLOR") or env.get("TERM", "dumb") in ("", "dumb"):
        return "none"
    if stream is not None and not (hasattr(stream, "isatty") and stream.isatty()):
        return "none"
    return "truecolor" if env.get("COLORTERM", "").lower() in ("truecolor", "24bit") else "256"


def grey_levels(image) -> np.ndarray:
    """The board as a person sees it: uint8 [28, 28], 255 = white board, 0 = full ink."""
    return (255 - np.round(quantize(image)[0] * 255)).astype(np.uint8)


def upscale(image, scale: int) -> np.ndarray:
    g = grey_levels(image)
    return np.repeat(np.repeat(g, scale, 0), scale, 1)


def _sgr(kind: str, grey: int, mode: str) -> str:
    if mode == "truecolor":
        return f"\x1b[{38 if kind == 'fg' else 48};2;{grey};{grey};{grey}m"
    code = int(_CODE256[np.abs(_GREY256 - int(grey)).argmin()])
    return f"\x1b[{38 if kind == 'fg' else 48};5;{code}m"


def render_image(image, mode: str = "256", scale: int = 1) -> list[str]:
    """One 28x28 image as ``14 * scale`` lines of ``28 * scale`` character cells.  In colour each
    cell is ``▀`` with the upper pixel as foreground and the lower as background (square pixels);
    with ``mode="none"`` each cell is a character of :data:`RAMP` for the two pixels' mean ink."""
    g = upscale(image, scale)
    top, bottom = g[0::2], g[1::2]
    lines = []
    if mode == "none":
        ink = 1.0 - (top.astype(np.float32) + bottom) / 510.0
        idx = np.round(ink * (len(RAMP) - 1)).astype(int)
        return ["".join(RAMP[i] for i in row) for row in idx]
    for t_row, b_row in zip(top, bottom):
        parts, fg, bg = [], None, None
        for t, b in zip(t_row, b_row):
            t, b = _sgr("fg", t, mode), _sgr("bg", b, mode)
            if t != fg:  # a colour is sent only when it changes
                parts.append(t)
                fg = t
            if b != bg:
                parts.append(b)
                bg = b
            parts.append("▀")
        lines.append("".join(parts) + "\x1b[0m")
    return lines


def visible_width(line: str) -> int:
    return len(_ANSI.sub("", line))


def render_pair(left, right, mode: str = "256", scale: int = 1, gap: int = 4) -> list[str]:
    """The two numerals side by side, ``gap`` blank cells apart."""
    return [a + " " * gap + b for a, b in zip(render_image(left, mode, scale), render_image(right, mode, scale))]


def pair_image(left, right, zoom: int = 8, gap: int = 16) -> np.ndarray:
    """The pair as one uint8 picture for an image viewer: the two boards, ``zoom`` times enlarged,
    on a grey frame, with "left" and "right" written under them."""
    size, border, band = 28 * zoom, gap, 28
    canvas = np.full((border + size + band, 2 * size + gap + 2 * border), 160, np.uint8)
    for j, img in enumerate((left, right)):
        x0 = border + j * (size + gap)
        canvas[border:border + size, x0:x0 + size] = upscale(img, zoom)
        cv2.putText(canvas, ("left", "right")[j], (x0 + size // 2 - 30, border + size + 21),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.7, 0, 1, cv2.LINE_AA)
    return canvas


def save_pair_png(query: Query, folder: str | Path, zoom: int = 8) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{query.run.replace('/', '_') or 'pair'}_i{query.iteration}_k{query.index}.png"
    if not cv2.imwrite(str(path), pair_image(query.left, query.right, zoom)):
        raise OSError(f"could not write {path}")
    return path

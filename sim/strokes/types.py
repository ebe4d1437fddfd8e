"""The basic strokes of papers 001 and 002 and the KanjiVG stroke types that make them.

Paper 001 trains six (section III-A and the epochs of III-B): horizontal, short and long
left-falling, horizontal-and-left-falling, right-falling, vertical-turn-right-hook
(:data:`PAPER_001_TYPES`).  Paper 002 trains six too but names five (section 3.1): horizontal,
short left-falling, right-falling, vertical-turn-right-hook and horizontal hook
(:data:`PAPER_002_TYPES`); the sixth row of its Fig. 5 is not named in the text.  KanjiVG has all
seven.  The papers' "short" and "long" left-falling strokes are both KanjiVG's ``㇒`` (P), told
apart by their length in the character's 109x109 frame (:attr:`StrokeType.length`); the
horizontal hook is KanjiVG's ``㇖`` (HG) with its variants ``㇖a`` and ``㇖b``.
"""
from __future__ import annotations

from dataclasses import dataclass


class StrokeTypeError(ValueError):
    """A stroke-type name that is not one of the seven; the message lists the valid names."""


@dataclass(frozen=True)
class StrokeType:
    """One of the papers' basic strokes and the KanjiVG strokes that make it.

    ``kvg_types``: the exact ``kvg:type`` labels taken (ambiguous labels such as ``㇔/㇏`` are
    left out); ``length``: the range of centreline length in KanjiVG units (the 109 frame) that
    separates short from long strokes of one KanjiVG type; ``pressure``: the brush pressure
    profile of the human stroke, knots ``(arc-length fraction, pressure)`` following the brush
    conventions of Chinese calligraphy (pressing at the start of a horizontal and its end,
    tapering out the left-falling strokes and the hook, swelling into the foot of the
    right-falling stroke).
    """

    name: str
    chinese: str
    kvg_types: tuple[str, ...]
    pressure: tuple[tuple[float, float], ...]
    length: tuple[float, float] = (0.0, float("inf"))
    description: str = ""


STROKE_TYPES: dict[str, StrokeType] = {
    t.name: t
    for t in (
        StrokeType("horizontal", "横 heng", ("㇐",), ((0.0, 3.0), (0.15, 2.2), (0.85, 2.2), (1.0, 3.0)),
                   description="left to right"),
        StrokeType("short_left_falling", "短撇 duan pie", ("㇒",), ((0.0, 3.0), (0.4, 2.4), (1.0, 0.6)),
                   length=(0.0, 26.0), description="short stroke falling to the lower left, tapering"),
        StrokeType("horizontal_left_falling", "横撇 heng pie", ("㇇",),
                   ((0.0, 2.6), (0.35, 2.2), (0.5, 2.8), (1.0, 0.6)),
                   description="horizontal, turning into a left-falling stroke"),
        StrokeType("right_falling", "捺 na", ("㇏",), ((0.0, 1.0), (0.6, 2.6), (0.85, 3.6), (1.0, 1.2)),
                   description="falling to the lower right, swelling into its foot"),
        StrokeType("long_left_falling", "长撇 chang pie", ("㇒",), ((0.0, 3.0), (0.5, 2.4), (1.0, 0.6)),
                   length=(44.0, float("inf")), description="long stroke falling to the lower left"),
        StrokeType("vertical_turn_right_hook", "竖弯钩 shu wan gou", ("㇟",),
                   ((0.0, 2.8), (0.4, 2.2), (0.85, 2.4), (1.0, 0.6)),
                   description="down, turning right, ending in an upward hook"),
        StrokeType("horizontal_hook", "横钩 heng gou", ("㇖", "㇖a", "㇖b"),
                   ((0.0, 3.0), (0.15, 2.2), (0.75, 2.4), (0.88, 3.0), (1.0, 0.6)),
                   description="left to right, pressing at the corner, hooking down to the left"),
    )
}
STROKE_NAMES: tuple[str, ...] = tuple(STROKE_TYPES)
PAPER_001_TYPES: tuple[str, ...] = ("horizontal", "short_left_falling", "horizontal_left_falling", "right_falling",
                                    "long_left_falling", "vertical_turn_right_hook")
PAPER_002_TYPES: tuple[str, ...] = ("horizontal", "short_left_falling", "right_falling", "vertical_turn_right_hook",
                                    "horizontal_hook")


def stroke_type(name: str) -> StrokeType:
    """The stroke type called ``name`` (case, spaces and hyphens are forgiven: ``"Right-falling"``).

    Raises :class:`StrokeTypeError` listing the valid names."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_").replace(",", "")
    key = key.replace("_and_", "_")
    if key not in STROKE_TYPES:
        raise StrokeTypeError(f"unknown stroke type {name!r}; valid stroke types: {', '.join(STROKE_NAMES)}")
    return STROKE_TYPES[key]


def resolve_types(names=None) -> tuple[str, ...]:
    """Validated canonical names, no duplicates: all seven when ``names`` is None or ``"all"``;
    else a list of names or one comma-separated string of them."""
    if names is None or (isinstance(names, str) and names.strip().lower() == "all"):
        return STROKE_NAMES
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    out = tuple(dict.fromkeys(stroke_type(n).name for n in names))
    if not out:
        raise StrokeTypeError(f"no stroke types given; valid stroke types: {', '.join(STROKE_NAMES)}")
    return out

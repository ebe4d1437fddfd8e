"""Real stroke samples (papers 001 section III-A, 002 section 3.1): :class:`StrokeSet` and
:func:`load_strokes`.

Each KanjiVG stroke becomes a sample: its centreline resampled at equal arc length (writing
direction preserved: index 0 is where the human brush lands), normalised into the 28x28 writing
frame (see :func:`normalise_centreline`), a brush pressure profile for its type, and a 28x28 image
drawn with the project's :class:`~sim.brush.BrushModel` and camera pipeline W(.) (through
:class:`~sim.fast_writer.FastWriter`, the same code path the generated strokes take).

Normalisation choice: the papers' real stroke images are strokes extracted from characters and
then "normalized" (002 section 3.1) or "trimmed" (002 eq. 9) to 28x28, so a stroke's size in its
character is not part of the data.  Each centreline is therefore scaled so that its longer side
spans ``frame_extent`` (20) paper units and centred in the [0, 28] frame before it is brushed:
the brush width relative to the stroke is that of a stroke written at full size, which is what
the robot does when it writes a stroke into the frame.  W(.) then crops, fits and centres real
and written strokes alike.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.brush import BrushModel
from sim.camera import Camera
from sim.datasets import stratified_indices
from sim.fast_writer import FastWriter
from sim.seeding import numpy_rng
from sim.strokes.kanjivg import KVG_FRAME, kanjivg_centrelines, select
from sim.strokes.svg import resample
from sim.strokes.types import STROKE_TYPES, StrokeType, StrokeTypeError, resolve_types, stroke_type

PAPER_FRAME = 28.0  # the writing frame [0, 28] (paper 000 eq. 4)


def normalise_centreline(lines: np.ndarray, extent: float = 20.0, size: float = PAPER_FRAME) -> np.ndarray:
    """Centrelines ``[..., n, 2]`` (any frame) -> the writing frame: longer side of the bounding
    box scaled to ``extent`` paper units, box centred at ``(size/2, size/2)``; aspect kept."""
    lines = np.asarray(lines, dtype=np.float64)
    lo, hi = lines.min(-2, keepdims=True), lines.max(-2, keepdims=True)
    span = np.maximum((hi - lo).max(-1, keepdims=True), 1e-9)
    return ((lines - (lo + hi) / 2) * (extent / span) + size / 2).astype(np.float32)


def pressure_profile(kind: StrokeType, n: int, scale: np.ndarray) -> np.ndarray:
    """Brush pressure ``[len(scale), n]`` along ``n`` equal-arc-length samples: the type's knots
    interpolated linearly, times a per-stroke ``scale`` (a writer's heavier or lighter hand),
    kept in ``(0, 5]`` so the brush stays on the board."""
    s = np.linspace(0.0, 1.0, n)
    knots = np.array(kind.pressure)
    base = np.interp(s, knots[:, 0], knots[:, 1])
    return np.clip(np.asarray(scale)[:, None] * base[None], 0.2, 5.0).astype(np.float32)


@dataclass(frozen=True)
class StrokeSet:
    """Real stroke samples.  ``labels`` index ``names``; points are in paper units of the
    [0, 28] writing frame, y downwards; index 0 of a centreline is where the human starts."""

    names: tuple[str, ...]
    images: np.ndarray  # [N, 1, 28, 28] float32, white ink on black (W output)
    labels: np.ndarray  # [N] int64
    centrelines: np.ndarray  # [N, n, 2] normalised writing frame (what is brushed)
    pressures: np.ndarray  # [N, n] brush pressure along the centreline
    char_centrelines: np.ndarray  # [N, n, 2] in the character's frame, scaled 109 -> 28
    sources: np.ndarray  # [N] KanjiVG path ids
    lengths: np.ndarray = field(default=None)  # [N] centreline length in the 109 frame

    def __len__(self):
        return len(self.labels)

    @property
    def starts(self) -> np.ndarray:
        """Where the human brush lands, ``[N, 2]``."""
        return self.centrelines[:, 0]

    @property
    def ends(self) -> np.ndarray:
        return self.centrelines[:, -1]

    @property
    def start_directions(self) -> np.ndarray:
        """Unit writing direction at the start (tangent over the first eighth of the stroke)."""
        k = max(1, self.centrelines.shape[1] // 8)
        d = self.centrelines[:, k] - self.centrelines[:, 0]
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)

    def label_of(self, name: str) -> int:
        kind = stroke_type(name)
        if kind.name not in self.names:
            raise StrokeTypeError(f"stroke type {kind.name!r} is not in this set; it holds {', '.join(self.names)}")
        return self.names.index(kind.name)

    def subset(self, idx) -> "StrokeSet":
        return StrokeSet(self.names, self.images[idx], self.labels[idx], self.centrelines[idx],
                         self.pressures[idx], self.char_centrelines[idx], self.sources[idx],
                         None if self.lengths is None else self.lengths[idx])

    def of(self, name: str) -> "StrokeSet":
        return self.subset(np.flatnonzero(self.labels == self.label_of(name)))

    def split(self, test_fraction: float = 0.25, seed: int = 0) -> tuple["StrokeSet", "StrokeSet"]:
        """Reproducible stratified split: (train, test)."""
        train, test = stratified_indices(self.labels, test_fraction, seed, classes=range(len(self.names)))
        return self.subset(train), self.subset(test)


def draw_strokes(centrelines: np.ndarray, pressures: np.ndarray, writer: FastWriter | None = None) -> np.ndarray:
    """Brush the tip paths ``(x, y, pressure)`` and pass the board through W(.): ``[N, 1, 28, 28]``."""
    writer = writer or FastWriter()
    paths = np.concatenate([centrelines, pressures[..., None]], -1).astype(np.float32)
    images, _, _ = writer.images(paths)
    return images


def resampled_tip_paths(centrelines: np.ndarray, pressures: np.ndarray, n: int) -> np.ndarray:
    """Tip paths ``[N, n, 3]`` (x, y, pressure) at ``n`` equal-arc-length points of each
    centreline ``[N, m, 2]`` with its pressure ``[N, m]`` (:func:`sim.strokes.svg.resample`): the
    real strokes as a learner that writes ``n`` points joined by straight segments would copy
    them (ends kept)."""
    paths = np.concatenate([np.asarray(centrelines), np.asarray(pressures)[..., None]], -1)
    return np.stack([resample(p, n) for p in paths]).astype(np.float32)


def load_strokes(types=None, per_type: int = 800, seed: int = 0, frame_extent: float = 20.0,
                 pressure_jitter: float = 0.25, brush: BrushModel | None = None,
                 camera: Camera | None = None, progress: bool = False) -> StrokeSet:
    """``per_type`` real strokes of each type (all seven by default), drawn at 28x28.

    The strokes of a type are a random choice among the distinct KanjiVG strokes of that type,
    drawn from the stream ``numpy_rng(seed, name, "real strokes")`` (so they do not depend on
    which other types are asked for); each gets a brush pressure profile scaled by a factor drawn uniformly from
    ``1 +- pressure_jitter``.  The same arguments give the same set."""
    names = resolve_types(types)
    if per_type < 1:
        raise ValueError(f"per_type must be at least 1; got {per_type}")
    kanjivg_centrelines(progress=progress)
    writer = FastWriter(brush=brush, camera=camera)
    parts = []
    for label, name in enumerate(names):
        kind = STROKE_TYPES[name]
        src, lines, lens = select(kind)
        if len(src) < per_type:
            raise ValueError(f"stroke type {name!r} has only {len(src)} distinct KanjiVG strokes; "
                             f"asked for per_type={per_type}")
        rng = numpy_rng(seed, name, "real strokes")  # a type's strokes do not depend on the others asked for
        pick = np.sort(rng.choice(len(src), per_type, replace=False))
        char = lines[pick] * (PAPER_FRAME / KVG_FRAME)
        centre = normalise_centreline(lines[pick], frame_extent)
        press = pressure_profile(kind, centre.shape[1], rng.uniform(1 - pressure_jitter, 1 + pressure_jitter, per_type))
        parts.append((draw_strokes(centre, press, writer), np.full(per_type, label, np.int64), centre, press,
                      char.astype(np.float32), src[pick], lens[pick]))
    cols = [np.concatenate(c) for c in zip(*parts)]
    return StrokeSet(names, *cols)

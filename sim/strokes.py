"""Real Chinese strokes from KanjiVG (DESIGN decision 9; papers 001 section III-A, 002 section 3.1).

KanjiVG (the ``kanjivg`` package, (c) Ulrich Apel, CC BY-SA 3.0, https://kanjivg.tagaini.net)
draws every stroke of about 6,700 characters (and their variant forms) as an SVG path along the
stroke's centreline, in writing order and writing direction, labelled with its CJK stroke type
(``kvg:type``, a character of the Unicode block "CJK Strokes").  This module

* parses the SVG files with the standard library (``xml.etree``) and the path ``d`` attribute
  itself (move, line, cubic and quadratic Beziers, absolute and relative, smooth variants);
* maps the six stroke types of the papers to KanjiVG types (:data:`STROKE_TYPES`): the papers'
  "short" and "long" left-falling strokes are both KanjiVG's ``㇒`` (P), told apart by their
  length in the character's 109x109 frame;
* turns each stroke into a sample: its centreline resampled at equal arc length (writing
  direction preserved: index 0 is where the human brush lands), normalised into the 28x28
  writing frame (see :func:`normalise_centreline`), a brush pressure profile for its type, and a
  28x28 image drawn with the project's :class:`~sim.brush.BrushModel` and camera pipeline W(.)
  (through :class:`~sim.writers.FastWriter`, the same code path the generated strokes take).

Normalisation choice: the papers' real stroke images are strokes extracted from characters and
then "normalized" (002 section 3.1) or "trimmed" (002 eq. 9) to 28x28, so a stroke's size in its
character is not part of the data.  Each centreline is therefore scaled so that its longer side
spans ``frame_extent`` (20) paper units and centred in the [0, 28] frame before it is brushed:
the brush width relative to the stroke is that of a stroke written at full size, which is what
the robot does when it writes a stroke into the frame.  W(.) then crops, fits and centres real
and written strokes alike.

Parsing all SVG files takes some seconds, so the parsed centrelines of the six types are kept on
disk under :func:`sim.classifier.cache_dir` (an ``.npz``, keyed by the kanjivg version and this
module's parser version).  Nothing is downloaded.
"""
from __future__ import annotations

import hashlib
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from sim.brush import BrushModel
from sim.camera import Camera
from sim.classifier import cache_dir
from sim.datasets import stratified_indices
from sim.writers import FastWriter

KVG_FRAME = 109.0  # KanjiVG's viewBox is 0 0 109 109
PAPER_FRAME = 28.0  # the writing frame [0, 28] (paper 000 eq. 4)
N_CENTRE = 32  # centreline samples per stroke (equal arc length)
PARSER_VERSION = 1


class StrokeTypeError(ValueError):
    """A stroke-type name that is not one of the six; the message lists the valid names."""


class KanjiVGError(ValueError):
    """KanjiVG data that is missing or cannot be parsed."""


@dataclass(frozen=True)
class StrokeType:
    """One of the papers' six basic strokes and the KanjiVG strokes that make it.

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
    )
}
STROKE_NAMES: tuple[str, ...] = tuple(STROKE_TYPES)


def stroke_type(name: str) -> StrokeType:
    """The stroke type called ``name`` (case, spaces and hyphens are forgiven: ``"Right-falling"``).

    Raises :class:`StrokeTypeError` listing the valid names."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_").replace(",", "")
    key = key.replace("_and_", "_")
    if key not in STROKE_TYPES:
        raise StrokeTypeError(f"unknown stroke type {name!r}; valid stroke types: {', '.join(STROKE_NAMES)}")
    return STROKE_TYPES[key]


def resolve_types(names=None) -> tuple[str, ...]:
    """Validated canonical names (all six when ``names`` is None); no duplicates."""
    if names is None:
        return STROKE_NAMES
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    out = tuple(dict.fromkeys(stroke_type(n).name for n in names))
    if not out:
        raise StrokeTypeError(f"no stroke types given; valid stroke types: {', '.join(STROKE_NAMES)}")
    return out


# --------------------------------------------------------------------------- SVG path parsing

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


def resample(poly: np.ndarray, n: int = N_CENTRE) -> np.ndarray:
    """``n`` points at equal arc length along a polyline (first and last points kept)."""
    poly = np.asarray(poly, dtype=np.float64)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    poly, seg = poly[keep], seg[seg > 1e-9]
    if len(poly) < 2:
        return np.repeat(poly[:1], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


# --------------------------------------------------------------------------- KanjiVG files


def kanjivg_dir() -> Path:
    """The folder of KanjiVG SVG files installed by the ``kanjivg`` package (``kanji/``)."""
    try:
        dist = metadata.distribution("kanjivg")
    except metadata.PackageNotFoundError:
        raise KanjiVGError("the kanjivg package is not installed; pip install kanjivg==20260714") from None
    path = Path(dist.locate_file("kanji"))
    if not path.is_dir():
        raise KanjiVGError(f"kanjivg is installed but its SVG folder is missing: {path}")
    return path


def kanjivg_version() -> str:
    return metadata.version("kanjivg")


@dataclass(frozen=True)
class RawStroke:
    source: str  # KanjiVG path id, e.g. "kvg:04e00-s1" (file variant suffixes kept)
    kvg_type: str
    polyline: np.ndarray  # [M, 2] centreline in the 109 frame, writing order


def iter_svg_strokes(path: Path, wanted: set[str] | None = None):
    """The stroke paths of one KanjiVG file, in stroke order (only ``wanted`` types if given)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise KanjiVGError(f"{path.name}: not valid SVG/XML: {exc}") from None
    for el in root.iter("{http://www.w3.org/2000/svg}path"):
        # the kvg namespace is declared as http://kanjivg.tagaini.net (DTD) or https://...
        # (the svg element) depending on the file: match the local name under either
        t = next((v for k, v in el.attrib.items() if k.startswith("{") and "kanjivg" in k
                  and k.endswith("}type")), None)
        d = el.get("d")
        if t is None or d is None or (wanted is not None and t not in wanted):
            continue
        yield RawStroke(el.get("id", path.stem), t, parse_path(d))


def _parse_all(folder: Path, wanted: set[str], progress: bool) -> dict[str, list[RawStroke]]:
    files = sorted(folder.glob("*.svg"))
    if not files:
        raise KanjiVGError(f"no SVG files in {folder}")
    it = files
    if progress:
        from tqdm import tqdm

        it = tqdm(files, desc="KanjiVG", unit="file", leave=False)
    out: dict[str, list[RawStroke]] = {t: [] for t in wanted}
    seen: set[bytes] = set()
    for f in it:
        for s in iter_svg_strokes(f, wanted):
            key = s.polyline.round(2).tobytes()  # variant files repeat shared strokes exactly
            if key in seen:
                continue
            seen.add(key)
            out[s.kvg_type].append(s)
    return out


def _cache_path(wanted: tuple[str, ...]) -> Path:
    h = hashlib.sha1(f"{kanjivg_version()}/{PARSER_VERSION}/{N_CENTRE}/{','.join(wanted)}".encode()).hexdigest()
    return cache_dir() / f"kanjivg-strokes-{h[:16]}.npz"


def kanjivg_centrelines(progress: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For every KanjiVG type used by :data:`STROKE_TYPES`: (sources ``[n]``, centrelines
    ``[n, N_CENTRE, 2]`` in the 109 frame, lengths ``[n]``), exact duplicates removed.

    Parsed once (a progress bar with ``progress``), kept on disk (``kanjivg-strokes-*.npz`` in
    :func:`cache_dir`) and in memory for the process."""
    key = str(_cache_path(_wanted()))
    if key not in _MEMORY:
        _MEMORY[key] = _load_or_parse(progress)
    return _MEMORY[key]


_MEMORY: dict[str, dict] = {}


def _wanted() -> tuple[str, ...]:
    return tuple(sorted({t for st in STROKE_TYPES.values() for t in st.kvg_types}))


def _load_or_parse(progress: bool) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    wanted = _wanted()
    path = _cache_path(wanted)
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {t: (z[f"src_{i}"], z[f"line_{i}"], z[f"len_{i}"]) for i, t in enumerate(wanted)}
        except (OSError, KeyError, ValueError):
            pass  # stale or truncated cache: parse again
    raw = _parse_all(kanjivg_dir(), set(wanted), progress)
    out = {}
    arrays = {}
    for i, t in enumerate(wanted):
        strokes = raw[t]
        src = np.array([s.source for s in strokes], dtype=str)
        lines = np.stack([resample(s.polyline) for s in strokes]).astype(np.float32)
        lens = np.array([arc_length(s.polyline) for s in strokes], dtype=np.float32)
        out[t] = (src, lines, lens)
        arrays.update({f"src_{i}": src, f"line_{i}": lines, f"len_{i}": lens})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + f".tmp{os.getpid()}.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return out


# --------------------------------------------------------------------------- samples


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


def available(name: str) -> int:
    """How many distinct KanjiVG strokes of this type exist."""
    return int(len(_select(stroke_type(name))[0]))


def _select(kind: StrokeType) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    data = kanjivg_centrelines()
    src, lines, lens = [], [], []
    for t in kind.kvg_types:
        s, l, n = data[t]
        keep = (n >= kind.length[0]) & (n < kind.length[1])
        src.append(s[keep])
        lines.append(l[keep])
        lens.append(n[keep])
    src = np.concatenate(src)
    order = np.argsort(src, kind="stable")  # a canonical order, independent of file listing
    return src[order], np.concatenate(lines)[order], np.concatenate(lens)[order]


def draw_strokes(centrelines: np.ndarray, pressures: np.ndarray, writer: FastWriter | None = None) -> np.ndarray:
    """Brush the tip paths ``(x, y, pressure)`` and pass the board through W(.): ``[N, 1, 28, 28]``."""
    writer = writer or FastWriter()
    paths = np.concatenate([centrelines, pressures[..., None]], -1).astype(np.float32)
    images, _, _ = writer.images(paths)
    return images


def load_strokes(types=None, per_type: int = 800, seed: int = 0, frame_extent: float = 20.0,
                 pressure_jitter: float = 0.25, brush: BrushModel | None = None,
                 camera: Camera | None = None, progress: bool = False) -> StrokeSet:
    """``per_type`` real strokes of each type (all six by default), drawn at 28x28.

    The strokes of a type are a seeded random choice among the distinct KanjiVG strokes of that
    type; each gets a brush pressure profile scaled by a factor drawn uniformly from
    ``1 +- pressure_jitter``.  The same arguments give the same set."""
    names = resolve_types(types)
    if per_type < 1:
        raise ValueError(f"per_type must be at least 1; got {per_type}")
    kanjivg_centrelines(progress=progress)
    writer = FastWriter(brush=brush, camera=camera)
    parts = []
    for label, name in enumerate(names):
        kind = STROKE_TYPES[name]
        src, lines, lens = _select(kind)
        if len(src) < per_type:
            raise ValueError(f"stroke type {name!r} has only {len(src)} distinct KanjiVG strokes; "
                             f"asked for per_type={per_type}")
        rng = np.random.default_rng([seed, label, 8])
        pick = np.sort(rng.choice(len(src), per_type, replace=False))
        char = lines[pick] * (PAPER_FRAME / KVG_FRAME)
        centre = normalise_centreline(lines[pick], frame_extent)
        press = pressure_profile(kind, centre.shape[1], rng.uniform(1 - pressure_jitter, 1 + pressure_jitter, per_type))
        parts.append((draw_strokes(centre, press, writer), np.full(per_type, label, np.int64), centre, press,
                      char.astype(np.float32), src[pick], lens[pick]))
    cols = [np.concatenate(c) for c in zip(*parts)]
    return StrokeSet(names, *cols)


# --------------------------------------------------------------------------- the camera in the loop


@dataclass(frozen=True)
class LoopCamera:
    """The camera of paper 002's writing loop (eq. 9): what the board shows *so far*.

    Paper 002 feeds the image written so far back to the LSTM at every loop.  W(.) (crop, fit
    the longer side to 20 px, centre the mass) would blow the first loop's single dot up to a
    disc filling the frame and would hide where on the board the pen is, which the next point
    must be placed relative to; so ``view="frame"`` (the default) images the fixed [0, 28]
    writing frame at 28x28 by exact area averaging of the brush raster, no refitting.
    ``view="trimmed"`` uses W(.) as eq. 9 literally says.  Either way the image is binarised
    (``threshold``), as 002 section 3.2 does before each loop, unless ``threshold`` is None.
    The final image given to the discriminator always goes through W(.), like the real strokes.
    """

    brush: BrushModel = field(default_factory=BrushModel)
    camera: Camera = field(default_factory=Camera)
    view: str = "frame"
    threshold: float | None = 0.5

    VIEWS = ("frame", "trimmed")

    def __post_init__(self):
        if self.view not in self.VIEWS:
            raise ValueError(f"unknown loop view {self.view!r}; choose one of {', '.join(self.VIEWS)}")

    def _weights(self) -> np.ndarray:
        """``A [28, board_px]``: output cell i (paper units [i, i+1]) over board pixels."""
        s, m, n = self.brush.px_per_unit, self.brush.margin, self.brush.board_px
        lo = (np.arange(28) + m) * s
        hi = lo + s
        k = np.arange(n)
        overlap = np.clip(np.minimum(hi[:, None], k[None] + 1) - np.maximum(lo[:, None], k[None]), 0, None)
        return (overlap / s).astype(np.float32)

    def __call__(self, tip_paths: np.ndarray) -> np.ndarray:
        """Tip paths ``[B, M, 3]`` (what the writer traced) -> images ``[B, 1, 28, 28]``."""
        ink = self.brush.render(tip_paths)
        if self.view == "frame":
            a = self._weights()
            img = np.clip(a @ ink @ a.T, 0.0, 1.0)[:, None]  # separable area average
        else:
            img, _ = self.camera(1.0 - ink)
        if self.threshold is not None:
            img = (img > self.threshold).astype(np.float32)
        return img.astype(np.float32)

"""Reading KanjiVG: the installed SVG files, their stroke paths and the distinct strokes of a type.

Parsing all SVG files takes some seconds, so the parsed centrelines of the types used by
:data:`~sim.strokes.types.STROKE_TYPES` are kept on disk under :func:`sim.classifier.cache_dir`
(an ``.npz``, keyed by the kanjivg version and this module's parser version) and in memory for
the process.  Nothing is downloaded.
"""
from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from sim.classifier import cache_dir
from sim.strokes.svg import KanjiVGError, arc_length, parse_path, resample
from sim.strokes.types import STROKE_TYPES, StrokeType, stroke_type

KVG_FRAME = 109.0  # KanjiVG's viewBox is 0 0 109 109
N_CENTRE = 32  # centreline samples per stroke (equal arc length)
PARSER_VERSION = 1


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
        lines = np.stack([resample(s.polyline, N_CENTRE) for s in strokes]).astype(np.float32)
        lens = np.array([arc_length(s.polyline) for s in strokes], dtype=np.float32)
        out[t] = (src, lines, lens)
        arrays.update({f"src_{i}": src, f"line_{i}": lines, f"len_{i}": lens})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + f".tmp{os.getpid()}.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return out


def available(name: str) -> int:
    """How many distinct KanjiVG strokes of this type exist."""
    return int(len(select(stroke_type(name))[0]))


def select(kind: StrokeType) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct KanjiVG strokes of ``kind``: (sources, centrelines in the 109 frame, lengths),
    in a canonical order (by source id, independent of the file listing)."""
    data = kanjivg_centrelines()
    src, lines, lens = [], [], []
    for t in kind.kvg_types:
        s, centrelines, n = data[t]
        keep = (n >= kind.length[0]) & (n < kind.length[1])
        src.append(s[keep])
        lines.append(centrelines[keep])
        lens.append(n[keep])
    src = np.concatenate(src)
    order = np.argsort(src, kind="stable")  # a canonical order, independent of file listing
    return src[order], np.concatenate(lines)[order], np.concatenate(lens)[order]

"""What binds a logged answer to what it answered, and the rows of a log to each other (DESIGN
decision 6: "a digest of both images and the run's settings, and a hash chaining the previous
row, so any edit is detectable").

* :func:`images_digest`: SHA-256 of the two images' 8-bit pixels, exactly what the person saw
  (:func:`pixels`, the quantisation of ``hitl.feedback.quantize`` and of the PNGs the log keeps);
* :func:`settings_digest`: SHA-256 of the run's settings as canonical JSON (sorted keys, no
  NaN), e.g. a study's identity or a session's ``HitlConfig`` and run;
* :func:`row_hash`: each row's hash covers the previous row's hash and the row's content (who,
  which run, numeral, iteration and pair, the images' digest, the trajectories' digests, the
  answer and its mu, the source, the time, the settings' digest), starting from the log's own
  :func:`genesis`: editing, deleting or reordering rows breaks the chain at the first row
  affected.
"""
from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np

UNRECORDED = "unrecorded"  # the settings digest of a row migrated from a version-1 log


def pixels(image) -> np.ndarray:
    """The 8-bit grey levels ``[28, 28]`` a screen shows (and the log keeps) of an image in [0, 1]."""
    return np.round(np.clip(np.asarray(image, np.float32).reshape(-1, 28, 28)[0], 0, 1) * 255).astype(np.uint8)


def image_to_png(image) -> bytes:
    ok, buf = cv2.imencode(".png", pixels(image))
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def png_to_pixels(blob: bytes) -> np.ndarray | None:
    """A logged PNG's 28x28 grey levels, or None if it is not one."""
    a = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_GRAYSCALE) if blob else None
    return a if a is not None and a.shape == (28, 28) else None


def _pixels_digest(left: np.ndarray, right: np.ndarray) -> str:
    h = hashlib.sha256(b"left")
    h.update(np.ascontiguousarray(left, np.uint8).tobytes())
    h.update(b"right")
    h.update(np.ascontiguousarray(right, np.uint8).tobytes())
    return h.hexdigest()


def images_digest(left, right) -> str:
    """The digest of a pair as shown: both images' 8-bit pixels, in order."""
    return _pixels_digest(pixels(left), pixels(right))


def pngs_digest(left_png: bytes, right_png: bytes) -> str | None:
    """The digest of a logged pair, from its PNGs (None if one is not a 28x28 PNG)."""
    left, right = png_to_pixels(left_png), png_to_pixels(right_png)
    return None if left is None or right is None else _pixels_digest(left, right)


def canonical_json(settings) -> str:
    """Settings as canonical JSON: the same settings always give the same text."""
    return json.dumps(settings if settings is not None else {}, sort_keys=True, separators=(",", ":"),
                      allow_nan=False, ensure_ascii=True, default=str)


def settings_digest(settings) -> str:
    return hashlib.sha256(canonical_json(settings).encode()).hexdigest()


def settings_diff(here: dict, there: dict, most: int = 3) -> str:
    """The settings that differ, as ``"hitl.T: 240 here, 200 in the log"`` (the first ``most``)."""
    def flat(d, prefix=""):
        out = {}
        for k, v in (d.items() if isinstance(d, dict) else ()):
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    a, b = flat(here), flat(there)
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "(none)") != b.get(k, "(none)"))
    parts = [f"{k}: {a.get(k, '(none)')!r} here, {b.get(k, '(none)')!r} in the log" for k in keys[:most]]
    if len(keys) > most:
        parts.append(f"and {len(keys) - most} more")
    return "; ".join(parts) or "the settings were not recorded"


def blob_digest(blob: bytes | None) -> str | None:
    return None if blob is None else hashlib.sha256(blob).hexdigest()


# the content a row's hash covers, in this order (hitl.log stores these columns)
CONTENT = ("run", "user", "numeral", "iteration", "k", "images", "left_traj", "right_traj", "answer", "mu",
           "source", "answered_at", "extra", "settings")
_BLOBS = ("left_traj", "right_traj")  # covered through their digests


def row_hash(prev: str, row: dict) -> str:
    """``SHA-256(prev || content)`` of a row (a mapping with the :data:`CONTENT` keys)."""
    content = [blob_digest(row[c]) if c in _BLOBS else row[c] for c in CONTENT]
    text = json.dumps(content, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    return hashlib.sha256(prev.encode() + b"\n" + text.encode()).hexdigest()


def genesis(log_id: str) -> str:
    """The chain's start: the 'previous hash' of a log's first row, unique to the log."""
    return hashlib.sha256(b"writing-lab comparison log\n" + log_id.encode()).hexdigest()

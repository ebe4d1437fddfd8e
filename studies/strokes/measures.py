"""What the strokes studies measure in a set of written strokes besides FID: variety, thickness
along the stroke, writing direction.

Papers 001 and 002 claim these in words only: 001 "64 samples ... all these trajectories were
not identical" and widths that vary along a stroke (its 20 width levels, eq. 3); 002 "the
variety of results was obtained based on the random vector of the c_0" and "some stroke's
writing sequence was in accordance with human writing habits" (section 3.2).  Each measure here
is defined so that the real strokes score what a human writer scores:

* variety (:func:`studies.metrics.variety`, shared with the numerals study): mean pairwise
  distance of the strokes' features in the judge's feature space (FID's,
  :mod:`studies.strokes.bench`), over that of as many held-out real strokes of the type.
  Real against real scores about 1; a generator that writes one stroke for every noise (mode
  collapse) scores 0.  :func:`distinct` counts the pixel-distinct images among 64 (paper 001's
  own, weaker, claim).
* :func:`thickness_profiles` and :func:`thickness_variation`: the brush's footprint radius along
  the pen-down path, by arc-length fraction; its coefficient of variation along a stroke
  (0 for a stroke of one width) and the correlation of the mean profile with the real strokes'
  (does the right-falling stroke swell into its foot where the real ones do?).
* :func:`direction_agreement`: whether a stroke runs in KanjiVG's point order: its pen-down path,
  resampled and normalised like the real centrelines, lies nearer its five nearest human strokes
  of the type in its own order than reversed.  KanjiVG's own held-out strokes score 1.0, the
  same strokes reversed 0.0 (a reversal swaps the two distances, so the reversed score is
  exactly one minus the forward one).  (A single mean centreline as the template fails for
  horizontal-and-left-falling strokes, whose proportions vary: 3% of held-out ones disagree.)
"""
from __future__ import annotations

import numpy as np

from sim.brush import BrushModel
from sim.strokes.dataset import normalise_centreline
from sim.strokes.svg import resample
from sim.trajectory import clip_to_bounds

DIRECTION_POINTS = 16  # samples along a stroke when comparing it with human strokes
DIRECTION_NEIGHBOURS = 5  # the human strokes a written one is compared with
THICKNESS_BINS = 10  # arc-length bins of a thickness profile


# --------------------------------------------------------------------------- distinct images


def distinct(images: np.ndarray, n: int = 64) -> int:
    """How many of the first ``n`` images are pixel-distinct (paper 001: 64 samples, 'not identical')."""
    x = np.asarray(images[:n], np.float32).reshape(min(n, len(images)), -1)
    return int(len(np.unique(np.round(x, 4), axis=0)))


# --------------------------------------------------------------------------- thickness


def thickness_profiles(tip_paths: np.ndarray, brush: BrushModel | None = None,
                       bins: int = THICKNESS_BINS) -> tuple[np.ndarray, np.ndarray]:
    """The footprint radius ``r0 + r1 e`` along each stroke's pen-down path, at ``bins`` equal
    arc-length fractions: (profiles ``[B, bins]``, valid ``[B]``).

    ``tip_paths [B, M, 3]`` are traced ``(x, y, e)`` with ``e > 0`` on the board (a writer's
    ``WriteResult.tip_paths``, or a real stroke's centreline with its pressure).  The pen-down
    samples are joined in order; a stroke with no length on the board is not valid."""
    brush = brush or BrushModel()
    paths = np.asarray(tip_paths, np.float64)
    out = np.zeros((len(paths), bins))
    valid = np.zeros(len(paths), bool)
    centres = (np.arange(bins) + 0.5) / bins
    for b, p in enumerate(paths):
        down = p[p[:, 2] > 0]
        if len(down) < 2:
            continue
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(down[:, :2], axis=0), axis=1))])
        if s[-1] < 1e-6:
            continue
        out[b] = brush.radius(np.interp(centres * s[-1], s, down[:, 2]))
        valid[b] = True
    return out, valid


def thickness_variation(written_profiles: np.ndarray, real_profiles: np.ndarray) -> dict:
    """How the thickness varies along written strokes against real ones (valid profiles only).

    ``cv``: the mean over strokes of the radius's coefficient of variation along the stroke
    (std over mean; 0 for a stroke of one width); ``ratio``: written ``cv`` over real ``cv``;
    ``profile_r``: Pearson correlation of the mean written and the mean real profile (1: the
    written strokes thicken and thin where the real ones do; NaN when one is flat)."""
    def cv(p):
        return float((p.std(1) / p.mean(1)).mean()) if len(p) else float("nan")

    w, r = np.asarray(written_profiles, np.float64), np.asarray(real_profiles, np.float64)
    mw, mr = (w.mean(0) if len(w) else np.full(r.shape[1], np.nan)), r.mean(0)
    flat = not np.isfinite(mw).all() or mw.std() < 1e-9 or mr.std() < 1e-9
    return {"cv": cv(w), "ratio": cv(w) / cv(r),
            "profile_r": float("nan") if flat else float(np.corrcoef(mw, mr)[0, 1])}


# --------------------------------------------------------------------------- direction


def normalised_path(points: np.ndarray, n: int = DIRECTION_POINTS) -> np.ndarray:
    """A polyline ``[m, 2]`` resampled at ``n`` equal arc-length points in writing order, in the
    frame the real centrelines live in (:func:`sim.strokes.dataset.normalise_centreline`)."""
    return normalise_centreline(resample(np.asarray(points, np.float64), n)[None])[0]


def human_paths(centrelines: np.ndarray, n: int = DIRECTION_POINTS) -> np.ndarray:
    """A type's real strokes as direction references ``[R, n, 2]``: resampled and normalised,
    index 0 where the brush lands."""
    return np.stack([normalised_path(c, n) for c in np.asarray(centrelines)])


def direction_agreement(points: np.ndarray, references: np.ndarray,
                        k: int = DIRECTION_NEIGHBOURS) -> tuple[np.ndarray, np.ndarray]:
    """Per stroke ``[B, m, 3]`` (waypoints ``(x, y, pressure)``, raw or clipped): (written in
    KanjiVG's point order, valid).

    The pen-down waypoints (pressure > 0 after clipping) are resampled and normalised like the
    ``references`` (:func:`human_paths`); the stroke agrees when its root-mean-square
    point-to-point distance to its ``k`` nearest human strokes is smaller in its own order than
    reversed (``k`` > 1: one odd human stroke cannot decide).  A stroke with fewer than two distinct pen-down points has
    no direction (not valid)."""
    pts = clip_to_bounds(np.asarray(points, np.float32))
    refs = np.asarray(references, np.float64)
    n = refs.shape[1]
    paths, valid = np.zeros((len(pts), n, 2)), np.zeros(len(pts), bool)
    for b, p in enumerate(pts):
        down = p[p[:, 2] > 0, :2]
        if len(down) >= 2 and np.ptp(down, axis=0).max() > 1e-6:
            paths[b], valid[b] = normalised_path(down, n), True
    k = min(k, len(refs))
    flat = refs.reshape(len(refs), -1)

    def nearest(q):  # mean RMS point-to-point distance to the k nearest references, [B]
        q = q.reshape(len(q), -1)
        d2 = (q * q).sum(1)[:, None] + (flat * flat).sum(1)[None] - 2 * q @ flat.T
        return np.sqrt(np.clip(np.partition(d2, k - 1, axis=1)[:, :k], 0, None) / n).mean(1)

    return valid & (nearest(paths) < nearest(paths[:, ::-1])), valid


def direction_fraction(points: np.ndarray, references: np.ndarray) -> float:
    """The fraction of strokes with a direction that run in KanjiVG's point order (NaN: none has one)."""
    ok, valid = direction_agreement(points, references)
    return float(ok[valid].mean()) if valid.any() else float("nan")

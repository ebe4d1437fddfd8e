"""The bench both strokes studies measure on: the real strokes, the judge, and the scores.

* :class:`StrokeBench`: the six types' real strokes from KanjiVG (:mod:`sim.strokes.dataset`),
  split into a training part (the discriminators' ``X_real``, the judge's training set) and a
  held-out part (FID's reference), and the *judge*: a stroke-type classifier
  (``cached_classifier("stroke_type", ...)``, its own seed; DESIGN decision 8: never the
  learner's discriminator) whose penultimate features are FID's feature space.
* :meth:`StrokeBench.evaluate`: FID and KID of written strokes against the held-out real strokes
  of their type (equal counts), and the fraction the judge classifies as their target type.
* :func:`human_direction`: whether a written stroke runs the way people write it (its first
  pen-down point nearer the human start point than its last one), which paper 002 describes
  only in words (section 3.2, "some stroke's writing sequence was in accordance with human
  writing habits").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.classifier import GlyphClassifier, cached_classifier
from sim.config import ConfigError
from sim.strokes.dataset import StrokeSet, load_strokes, normalise_centreline
from sim.trajectory import clip_to_bounds
from studies.metrics import FeatureExtractor, fid, kid


@dataclass
class StrokeBench:
    data: StrokeSet  # all six types
    train: StrokeSet
    test: StrokeSet
    judge: GlyphClassifier
    features: FeatureExtractor
    human_starts: dict  # type -> mean human start point in the normalised frame [2]

    def real(self, name: str) -> np.ndarray:
        """``X_real`` for the discriminator of ``name`` (the training part)."""
        return self.train.of(name).images

    def mean_image(self, name: str) -> np.ndarray:
        """Eq. 16 of paper 002: the mean real image of the type, ``h_0``'s source."""
        return self.real(name).mean(0)

    def check_eval_size(self, n: int):
        small = min(len(self.test.of(t)) for t in self.data.names)
        if n > small or n < 2:
            raise ConfigError(f"n_eval={n} must lie in 2..{small} (held-out real strokes per type)")

    def evaluate(self, name: str, images: np.ndarray, seed: int = 0) -> dict:
        """FID and KID against ``len(images)`` held-out real strokes of ``name``; judge accuracy."""
        n = len(images)
        ref = self.test.of(name).images
        if n > len(ref):
            raise ValueError(f"{n} written strokes but only {len(ref)} held-out real ones of {name}")
        ref = ref[np.random.default_rng(seed).choice(len(ref), n, replace=False)] if n < len(ref) else ref
        fw, fr = self.features(images), self.features(ref)
        label = self.data.names.index(name)
        acc = float((self.judge.predict_proba(images).argmax(-1) == label).mean())
        empty = float((np.asarray(images).reshape(n, -1).max(1) <= 0).mean())  # no ink on the board
        return {"fid": fid(fw, fr), "kid": kid(fw, fr, subset_size=min(100, n)), "accuracy": acc, "empty": empty}

    def real_floor(self, name: str, n: int) -> float:
        """FID between n training and n held-out real strokes: what 'as real as real' scores."""
        a = self.train.of(name).images[:n]
        b = self.test.of(name).images[:n]
        return fid(self.features(a), self.features(b))

    def judge_accuracy(self) -> float:
        return float((self.judge.predict_proba(self.test.images).argmax(-1) == self.test.labels).mean())


def prepare(per_type: int = 800, seed: int = 0, judge_seed: int = 202, judge_epochs: int = 12,
            progress: bool = False) -> StrokeBench:
    """Real strokes of all six types (the judge always knows all six) and the judge."""
    data = load_strokes(None, per_type=per_type, seed=seed, progress=progress)
    train, test = data.split(0.25, seed=seed)
    judge = cached_classifier("stroke_type", train.images, train.labels, len(data.names), seed=judge_seed,
                              epochs=judge_epochs, progress=progress)
    starts = {}
    for name in data.names:
        s = data.of(name)
        starts[name] = s.starts.mean(0)
    return StrokeBench(data, train, test, judge, FeatureExtractor(judge), starts)


def human_direction(points: np.ndarray, human_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per stroke ``[B, n, 3]`` (written waypoints, raw or clipped): (in human direction, valid).

    The pen-down waypoints (pressure > 0 after clipping) are normalised into the frame the real
    centrelines live in (:func:`sim.strokes.dataset.normalise_centreline`: bounding box's longer side
    20 units, centred); the stroke runs the human way when its first pen-down point is nearer
    the type's mean human start point than its last pen-down point is.  A stroke with fewer than
    two distinct pen-down points has no direction (``valid`` False)."""
    pts = clip_to_bounds(np.asarray(points, np.float32))
    out = np.zeros(len(pts), bool)
    valid = np.zeros(len(pts), bool)
    for b, p in enumerate(pts):
        down = p[p[:, 2] > 0, :2]
        if len(down) < 2 or np.ptp(down, axis=0).max() < 1e-6:
            continue
        q = normalise_centreline(down[None])[0]
        valid[b] = True
        out[b] = np.linalg.norm(q[0] - human_start) < np.linalg.norm(q[-1] - human_start)
    return out, valid


def direction_fraction(points: np.ndarray, human_start: np.ndarray) -> float:
    ok, valid = human_direction(points, human_start)
    return float(ok[valid].mean()) if valid.any() else float("nan")

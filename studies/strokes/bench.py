"""The bench both strokes studies measure on: the real strokes, the judge, and the scores.

* :class:`StrokeBench`: every type's real strokes from KanjiVG (:mod:`sim.strokes.dataset`),
  split three ways: a training part (the discriminators' ``X_real``, the judge's training set),
  a validation part (model selection, :meth:`StrokeBench.validate`) and a held-out part (the
  reference of the FID the reports give, :meth:`StrokeBench.evaluate`; nothing that decides
  anything reads it); and the *judge*: a stroke-type classifier
  (``cached_classifier("stroke_type", ...)``, its own seed; DESIGN decision 8: never the
  learner's discriminator) whose penultimate features are FID's feature space, not Inception's.
* :meth:`StrokeBench.evaluate`: FID of written strokes against as many held-out real strokes of
  their type and the fraction the judge classifies as their target type (every checkpoint);
  :meth:`StrokeBench.measure`: KID and the measures of :mod:`studies.strokes.measures` (variety,
  thickness along the stroke, writing direction) of the kept strokes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from hitl.strokes.adversarial import Written
from sim.classifier import GlyphClassifier, cached_classifier
from sim.config import ConfigError
from sim.fast_writer import FastWriter
from sim.strokes.dataset import StrokeSet, load_strokes, resampled_tip_paths
from studies.metrics import FeatureExtractor, fid, kid, variety
from studies.strokes.measures import direction_fraction, distinct, human_paths, thickness_profiles, thickness_variation

TEST_FRACTION = 0.25  # of each type's real strokes: held out for the reported FID
VALIDATION_FRACTION = 0.125  # of each type's real strokes: model selection
# the real strokes model selection may compare written strokes against (never the held-out ones)
SELECTION_REFERENCES = ("validation", "train+validation")
FLOOR_DRAWS = 30  # sets of training strokes the real floor (and the rewritten copies' FID) is the mean over


def real_tip_paths(strokes: StrokeSet) -> np.ndarray:
    """Real strokes as the brush traced them: centreline and pressure ``[N, n, 3]``."""
    return np.concatenate([strokes.centrelines, strokes.pressures[..., None]], -1)


@dataclass
class StrokeBench:
    data: StrokeSet  # all types
    train: StrokeSet  # D's X_real, the judge's training set, the direction references
    validation: StrokeSet  # model selection only
    test: StrokeSet  # held out: the FID the reports give
    judge: GlyphClassifier
    features: FeatureExtractor
    human_starts: dict  # type -> mean human start point in the normalised frame [2] (the start reward)
    human_paths: dict  # type -> its training strokes as direction references [R, 16, 2]
    _cache: dict = field(default_factory=dict, repr=False)  # the real strokes' judge features

    def real(self, name: str) -> np.ndarray:
        """``X_real`` for the discriminator of ``name`` (the training part)."""
        return self.train.of(name).images

    def mean_image(self, name: str) -> np.ndarray:
        """Eq. 16 of paper 002: the mean real image of the type, ``h_0``'s source."""
        return self.real(name).mean(0)

    def n_validation(self, name: str) -> int:
        return len(self.validation.of(name))

    def check_eval_size(self, n: int):
        small = min(len(self.test.of(t)) for t in self.data.names)
        if n > small or n < 2:
            raise ConfigError(f"n_eval={n} must lie in 2..{small} (held-out real strokes per type)")

    def validate(self, name: str, images: np.ndarray, reference: str = "validation") -> dict:
        """FID and variety of written strokes of ``name`` against the real strokes ``reference``
        names (:data:`SELECTION_REFERENCES`): the numbers model selection reads, never the
        held-out part.  ``"validation"`` compares as many written strokes as the validation split
        holds (100 of 800); ``"train+validation"`` any number against the training and validation
        strokes together (600 of 800: a 128-feature covariance estimated from 100 strokes is
        singular, from 600 it is not)."""
        if reference not in SELECTION_REFERENCES:
            raise ValueError(f"reference must be one of {', '.join(SELECTION_REFERENCES)}; got {reference!r}")
        ref = self._features(reference, name)
        if reference == "validation" and len(images) != len(ref):
            raise ValueError(f"validation compares {len(ref)} written strokes of {name}; got {len(images)}")
        fw = self.features(images)
        return {"fid": fid(fw, ref, allow_unequal=True), "variety": variety(fw, ref, allow_unequal=True)}

    def held_out(self, name: str, n: int, seed: int = 0) -> StrokeSet:
        """``n`` held-out real strokes of ``name``: all of them, or a fixed choice by ``seed``."""
        held = self.test.of(name)
        if n > len(held):
            raise ValueError(f"{n} written strokes but only {len(held)} held-out real ones of {name}")
        if n == len(held):
            return held
        return held.subset(np.sort(np.random.default_rng(seed).choice(len(held), n, replace=False)))

    def evaluate(self, name: str, images: np.ndarray, seed: int = 0) -> dict:
        """What every checkpoint scores (cheap): FID of written strokes against as many held-out
        real strokes of ``name`` (:meth:`held_out`), the judge's accuracy, empty strokes."""
        images = np.asarray(images)
        n = len(images)
        fw = self.features(images)
        fr, _ = self._reference(name, n, seed)
        label = self.data.names.index(name)
        with torch.no_grad():  # the judge's class scores from the same features (fc2; dropout is off in eval)
            acc = float((self.judge.fc2(torch.as_tensor(fw, dtype=torch.float32)).argmax(-1) == label).float().mean())
        empty = float((images.reshape(n, -1).max(1) <= 0).mean())  # no ink on the board
        return {"fid": fid(fw, fr), "accuracy": acc, "empty": empty}

    def measure(self, name: str, written: Written, seed: int = 0) -> dict:
        """What the kept strokes are measured by besides FID, against the same held-out strokes:
        KID, variety, distinct images of 64, thickness along the stroke, writing direction."""
        images = np.asarray(written.images)
        fw = self.features(images)
        fr, rp = self._reference(name, len(images), seed)
        wp, wv = thickness_profiles(written.tip_paths)
        thick = thickness_variation(wp[wv], rp)
        return {"kid": kid(fw, fr, subset_size=min(100, len(images))), "variety": variety(fw, fr),
                "distinct_of_64": distinct(images), "thickness_cv": thick["cv"],
                "thickness_ratio": thick["ratio"], "thickness_r": thick["profile_r"],
                "direction": direction_fraction(written.points, self.human_paths[name])}

    def _features(self, part: str, name: str) -> np.ndarray:
        """The judge's features of the real strokes of ``name`` in ``part`` (``"train"``,
        ``"validation"``, or both, ``"train+validation"``; cached)."""
        key = (part, name)
        if key not in self._cache:
            self._cache[key] = (np.concatenate([self._features(p, name) for p in part.split("+")]) if "+" in part
                                else self.features(getattr(self, part).of(name).images))
        return self._cache[key]

    def _reference(self, name: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """The held-out reference's judge features and valid thickness profiles (cached)."""
        key = ("reference", name, n, seed)
        if key not in self._cache:
            held = self.held_out(name, n, seed)
            rp, rv = thickness_profiles(real_tip_paths(held))
            self._cache[key] = (self.features(held.images), rp[rv])
        return self._cache[key]

    def real_floor(self, name: str, n: int) -> float:
        """What 'as real as real' scores: the mean FID of ``FLOOR_DRAWS`` sets of ``n`` training
        real strokes (:meth:`training_subsets`) against the held-out reference written strokes
        are scored on.  One set's FID is a noisy estimate of it: it spreads several-fold over the
        sets for some types, so the floor is their mean."""
        fr, _ = self._reference(name, n, 0)
        feats = self._features("train", name)
        return float(np.mean([fid(feats[s], fr) for s in self.training_subsets(name, n)]))

    def training_subsets(self, name: str, n: int) -> list[np.ndarray]:
        """``FLOOR_DRAWS`` fixed choices of ``n`` of the training strokes of ``name`` (sorted indices)."""
        count = len(self.train.of(name))
        if n > count:
            raise ValueError(f"{n} strokes asked of {count} training real strokes of {name}")
        rng = np.random.default_rng([FLOOR_DRAWS, self.data.names.index(name), n])
        return [np.sort(rng.choice(count, n, replace=False)) for _ in range(FLOOR_DRAWS)]

    def rewritten_fid(self, name: str, n: int, points: int, nearest=None) -> float:
        """FID of ``n`` training real strokes rewritten through a learner's actions, against the
        held-out reference a checkpoint's strokes are scored on (the mean over the floor's
        sets of training strokes, :meth:`training_subsets`): each resampled at ``points``
        equal-arc-length points (:func:`~sim.strokes.dataset.resampled_tip_paths`), moved to
        the nearest trajectory the learner can write (``nearest``, e.g. G's pixel centres and
        width levels; none for the LSTM's continuous points) and written by the fast writer.
        What a learner of ``points`` straight segments scores if it copied real strokes: how much
        of the gap to :meth:`real_floor` its actions alone leave (equal arc length is a copy, not
        the best one: points placed on a stroke's corners can do better)."""
        paths = self.demonstrations(name, points)
        if nearest is not None:
            paths = nearest(paths)
        images = np.asarray(FastWriter(n_points=points).write(paths).images)
        fr, _ = self._reference(name, n, 0)
        feats = self.features(images)
        return float(np.mean([fid(feats[s], fr) for s in self.training_subsets(name, n)]))

    def demonstrations(self, name: str, points: int) -> np.ndarray:
        """The training real strokes of ``name`` as trajectories of ``points`` equal-arc-length
        points ``[N, points, 3]`` (x, y, pressure; KanjiVG's point order): what behaviour cloning
        fits (the training part only, as D's ``X_real``)."""
        train = self.train.of(name)
        return resampled_tip_paths(train.centrelines, train.pressures, points)

    def judge_accuracy(self) -> float:
        return float((self.judge.predict_proba(self.test.images).argmax(-1) == self.test.labels).mean())


def split_three(data: StrokeSet, seed: int = 0) -> tuple[StrokeSet, StrokeSet, StrokeSet]:
    """(train, validation, test): :data:`TEST_FRACTION` of each type held out, then
    :data:`VALIDATION_FRACTION` of the whole taken from the rest (800 per type: 500, 100, 200)."""
    rest, test = data.split(TEST_FRACTION, seed=seed)
    train, validation = rest.split(VALIDATION_FRACTION / (1 - TEST_FRACTION), seed=seed)
    return train, validation, test


def prepare(per_type: int = 800, seed: int = 0, judge_seed: int = 202, judge_epochs: int = 12,
            progress: bool = False) -> StrokeBench:
    """Real strokes of all types (the judge always knows all of them), their split and the judge."""
    data = load_strokes(None, per_type=per_type, seed=seed, progress=progress)
    train, validation, test = split_three(data, seed)
    judge = cached_classifier("stroke_type", train.images, train.labels, len(data.names), seed=judge_seed,
                              epochs=judge_epochs, progress=progress)
    starts = {name: train.of(name).starts.mean(0) for name in data.names}
    paths = {name: human_paths(train.of(name).centrelines) for name in data.names}
    return StrokeBench(data, train, validation, test, judge, FeatureExtractor(judge), starts, paths)

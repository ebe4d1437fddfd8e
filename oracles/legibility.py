"""The legibility judge: does an image read as the numeral it should show?

A person dislikes a numeral that does not read as the one asked for, whatever its style.  The
oracles stand in for that judgement with a digit classifier trained on the project's MNIST
training split (``stratified_split(mnist_5k(), 0.2, seed=0)[0]``) under its own role and seed
(``"legibility"``, 202), so it shares no weights and no training seed with the FID feature
network (``"fid"``, 101) or the learner's discriminator (DESIGN decision 8: the judge is
independent of what is judged).  It is trained once, cached on disk by
:func:`sim.classifier.cached_classifier`, loaded lazily and shared by every oracle user.

The judge reads two things from one forward pass:

* ``p``: the classifier's probability of the asked numeral, in [0, 1];
* ``atypicality``: how far the image's penultimate features lie from ordinary handwriting of
  that numeral.  With ``d`` the Mahalanobis distance to the numeral's mean feature vector
  (class-conditional Gaussians with a shared, lightly shrunk covariance fitted on the training
  digits, Lee et al. 2018), ``atypicality = (d - q99) / spread``, where ``q99`` is the 99th
  percentile and ``spread`` the IQR / 1.349 of ``d`` over the training digits of the numeral.
  It is <= 0 for 99% of real digits; a shape that fools the classifier without looking like
  any real digit (an open "U" read as a 0 with p = 1) scores about 2.  Range (-inf, inf).

Precision: on CPUs with native bfloat16 (AVX512-BF16 or AMX, where oneDNN runs bfloat16
convolutions about 3x faster) the judge runs under bfloat16 autocast; elsewhere in float32.
The two agree to about 0.01 in probability (measured: max |dp| = 0.013 over 5,000 MNIST digits
and 2,000 random scribbles, 3 of 7,000 argmaxes flipped, all on scribbles).  Set
``WRITING_LAB_LEGIBILITY_PRECISION=float32`` (or ``bfloat16``) to choose; the statistics of
the atypicality are computed in the same precision as the judgements.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass

import numpy as np

ROLE = "legibility"
SEED = 202
_CHUNK = 256  # inference batch: small batches stay in cache and run fastest on a CPU
_SHRINK = 1e-3  # covariance shrinkage towards its mean variance
_lock = threading.Lock()
_judge = None


def precision() -> str:
    """``"bfloat16"`` or ``"float32"``: how the judge runs on this machine (see module doc)."""
    forced = os.environ.get("WRITING_LAB_LEGIBILITY_PRECISION")
    if forced:
        if forced not in ("bfloat16", "float32"):
            raise ValueError(f"WRITING_LAB_LEGIBILITY_PRECISION must be bfloat16 or float32; got {forced!r}")
        return forced
    import torch

    try:
        native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        native = False
    return "bfloat16" if native else "float32"


@dataclass(frozen=True)
class _Judge:
    model: object  # GlyphClassifier in channels-last layout
    means: np.ndarray  # [10, 128] class means of the features
    precision: np.ndarray  # [128, 128] inverse of the shared covariance
    q99: np.ndarray  # [10] 99th percentile of the training digits' distances
    spread: np.ndarray  # [10] IQR / 1.349 of those distances
    dtype: str  # "bfloat16" or "float32"


def _forward(model, x: np.ndarray, dtype: str) -> tuple[np.ndarray, np.ndarray]:
    """(class probabilities [B, 10], features [B, 128]) in chunks."""
    import torch
    import torch.nn.functional as F

    probs = np.empty((len(x), model.n_classes), np.float32)
    feats = np.empty((len(x), model.feature_dim), np.float32)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bfloat16"):
        for i in range(0, len(x), _CHUNK):
            xb = torch.from_numpy(np.array(x[i:i + _CHUNK], dtype=np.float32, copy=True))
            f = model.features(xb.contiguous(memory_format=torch.channels_last))
            logits = model.fc2(f)  # = model(x) in eval mode (no dropout)
            feats[i:i + _CHUNK] = f.float().numpy()
            probs[i:i + _CHUNK] = F.softmax(logits.float(), -1).numpy()
    return probs, feats


def _mahalanobis(j: _Judge, feats: np.ndarray, numerals: np.ndarray) -> np.ndarray:
    r = feats.astype(np.float64) - j.means[numerals]
    return np.sqrt(np.maximum(((r @ j.precision) * r).sum(1), 0.0))


def judge() -> _Judge:
    """The shared legibility judge (trained or loaded on first use)."""
    global _judge
    with _lock:
        if _judge is None:
            import torch

            from sim.classifier import GlyphClassifier, cached_classifier
            from sim.datasets import mnist_5k, stratified_split

            train = stratified_split(mnist_5k(), 0.2, seed=0)[0]
            trained = cached_classifier(ROLE, train.images, train.labels, 10, seed=SEED)
            # an inference copy in channels-last layout (about twice as fast on a CPU)
            model = GlyphClassifier(trained.n_classes)
            model.load_state_dict(trained.state_dict())
            model.eval()
            model = model.to(memory_format=torch.channels_last)
            dtype = precision()
            _, feats = _forward(model, train.images, dtype)
            f = feats.astype(np.float64)
            means = np.stack([f[train.labels == c].mean(0) for c in range(10)])
            r = f - means[train.labels]
            cov = r.T @ r / len(r)
            cov += _SHRINK * np.trace(cov) / len(cov) * np.eye(len(cov))
            j = _Judge(model, means, np.linalg.inv(cov), np.zeros(10), np.ones(10), dtype)
            d = _mahalanobis(j, feats, train.labels)
            q25, q75, q99 = (np.array([np.percentile(d[train.labels == c], q) for c in range(10)])
                             for q in (25, 75, 99))
            _judge = _Judge(model, means, j.precision, q99, np.maximum((q75 - q25) / 1.349, 1e-6), dtype)
        return _judge


def legibility_classifier():
    """The shared legibility classifier (a ``GlyphClassifier``)."""
    return judge().model


def _as_batch(images) -> np.ndarray:
    x = np.asarray(images, dtype=np.float32)
    if x.ndim == 3:
        x = x[:, None]
    if x.ndim != 4 or x.shape[1:] != (1, 28, 28):
        raise ValueError(f"images must be [B, 1, 28, 28] or [B, 28, 28]; got shape {np.shape(images)}")
    return x


def read(images, numerals) -> tuple[np.ndarray, np.ndarray]:
    """(``p`` of the asked numeral, ``atypicality``), float64 ``[B]`` each (see module doc)."""
    x = _as_batch(images)
    j = judge()
    nums = np.broadcast_to(np.asarray(numerals, dtype=np.int64), (len(x),))
    probs, feats = _forward(j.model, x, j.dtype)
    p = probs[np.arange(len(x)), nums].astype(np.float64)
    atyp = (_mahalanobis(j, feats, nums) - j.q99[nums]) / j.spread[nums]
    return p, atyp


def class_probabilities(images) -> np.ndarray:
    """``[B, 10]`` class probabilities of images ``[B, 1, 28, 28]`` or ``[B, 28, 28]``."""
    j = judge()
    return _forward(j.model, _as_batch(images), j.dtype)[0]


def numeral_probability(images, numerals) -> np.ndarray:
    """P(image reads as its numeral) under the legibility classifier, float64 ``[B]``."""
    return read(images, numerals)[0]

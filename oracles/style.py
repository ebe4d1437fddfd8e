"""Style measurements of written numerals, from the image alone (DESIGN decision 7).

A person judging the robot's writing sees the board, never the trajectory, so every
measurement here reads an MNIST-style image (``[B, 1, 28, 28]`` or ``[B, 28, 28]``, white ink on
black, values in ``[0, 1]``, as W(.) makes them).  Each returns one float64 per image; the last
column gives the 1st-99th percentiles over the 5,000 MNIST digits:

==================  ===========================================================  =========  ==========
measurement         what it measures                                             range      MNIST 1-99%
==================  ===========================================================  =========  ==========
``slant``           lean from second-order moments, ``atan(-mu_xy / mu_yy)``    (-90, 90)  -29 .. 38
                    in degrees: + leans right (italic), 0 upright, - left        deg
``sharpness``       angularity of the line: the turning-weighted mean local      [0, 1]     .01 .. .37
                    turning of the skeleton (read on a 2.5 px ring, above 0.25
                    rad of digitisation noise), divided by pi.  Corners score
                    high, curves low, a straight stroke 0
``print_likeness``  closeness to printed glyphs of the same numeral,            (0, 1]     .06 .. .57
                    ``exp(-d)`` with ``d`` the smallest symmetric chamfer
                    distance (px) between the glyph's skeleton and those of the
                    numeral in OpenCV's Hershey simplex, duplex, complex and
                    triplex fonts, each normalised by W(.)
``thickness``       mean stroke width (px of the 28x28 image) along the          [0, 28)    0.9 .. 4.3
                    skeleton, from the distance to the nearest background pixel  px
``contrast``        thick-thin contrast, the brush's signature: coefficient of   [0, inf)   .11 .. .47
                    variation (std / mean) of the local stroke width
``aspect``          deslanted width over height from moments,                    (0, inf)   .13 .. 1.3
                    ``sqrt((mu_xx - mu_xy^2 / mu_yy) / mu_yy)``: w/h for a
                    rectangle, sheared or not; small for a plain "1"
``roundness``       how nearly the outline fills a circle: isoperimetric         (0, 1]     .35 .. .96
                    quotient ``4 pi A / P^2`` of the convex hull (1 disc, pi/4
                    square, -> 0 line)
==================  ===========================================================  =========  ==========

Absolute size is not a measurement: W(.) fits every glyph's longer side to 20 px, so only the
aspect ratio survives.  ``slant`` and ``aspect`` read the grey image; the others read a copy
upsampled twice (56x56, bilinear, thresholded at half the glyph's peak) and its Guo-Hall
skeleton, with the spur that thick strokes leave at an acute corner pruned
(:mod:`oracles.skeleton`), which makes them insensitive to the stroke's width where they
should be.  Skeleton pixels near a junction (crossing strokes) count for neither sharpness nor
stroke width.  An empty image measures NaN.

Limits, measured: at 28x28 with 2-3 px strokes, sharpness tells a polyline from a smooth
curve through the same points when the corners turn by up to about 120 degrees; for acuter
zigzags (a "W") the interpolating curve must turn as sharply and the two score alike.

:func:`measure` computes all of them in one pass (about 11,000 images per CPU-second; the
skeleton measurements are the numba kernels of :mod:`oracles.measure_kernels`, print-likeness
compares with the printed templates of :mod:`oracles.hershey`); :func:`reference_stats` gives
the per-numeral median and spread of each measurement on the project's MNIST training digits
(:class:`oracles.reference.ReferenceStats`), which oracle users use to state targets relative
to ordinary handwriting ("z" units); :func:`descriptors` is every measurement in those units.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from oracles import hershey
from oracles.images import as_images, as_numerals
from oracles.measure_kernels import skeleton_measures
from oracles.reference import ReferenceStats


@dataclass(frozen=True)
class Measurement:
    name: str
    unit: str
    low: float
    high: float
    doc: str


MEASUREMENTS: dict[str, Measurement] = {m.name: m for m in (
    Measurement("slant", "deg", -90.0, 90.0, "lean from second-order moments; + right (italic), - left"),
    Measurement("sharpness", "", 0.0, 1.0, "angularity: turning-weighted mean local turning of the skeleton / pi"),
    Measurement("print_likeness", "", 0.0, 1.0, "exp(-chamfer distance in px) to the closest Hershey-font glyph"),
    Measurement("thickness", "px", 0.0, 28.0, "mean stroke width along the skeleton"),
    Measurement("contrast", "", 0.0, np.inf, "coefficient of variation of the stroke width (thick-thin)"),
    Measurement("aspect", "", 0.0, np.inf, "deslanted width / height from moments"),
    Measurement("roundness", "", 0.0, 1.0, "isoperimetric quotient 4 pi A / P^2 of the convex hull"),
)}
NAMES = tuple(MEASUREMENTS)


# --------------------------------------------------------------------------- moments

def _moments(x: np.ndarray):
    """Central second moments of the grey image (mass-weighted), x to the right, y down."""
    m = x.sum((1, 2)).astype(np.float64)
    idx = np.arange(28, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        cx = (x.sum(1) @ idx) / m
        cy = (x.sum(2) @ idx) / m
        dx = idx[None, :] - cx[:, None]
        dy = idx[None, :] - cy[:, None]
        mxx = np.einsum("bx,byx->b", dx * dx, x) / m
        myy = np.einsum("by,byx->b", dy * dy, x) / m
        mxy = np.einsum("by,bx,byx->b", dy, dx, x) / m
    return mxx, myy, mxy


def slant(images) -> np.ndarray:
    """Slant in degrees, (-90, 90): ``atan(-mu_xy / mu_yy)``, + right-leaning.

    A shear ``x' = x + s (y_c - y)`` (top moved right by ``s`` per unit height) adds exactly
    ``s`` to ``-mu_xy / mu_yy``, and W(.)'s uniform fitting leaves the ratio unchanged."""
    mxx, myy, mxy = _moments(as_images(images))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.degrees(np.arctan(-mxy / myy))


def aspect(images) -> np.ndarray:
    """Deslanted width / height from moments, ``sqrt((mu_xx - mu_xy^2/mu_yy) / mu_yy)``."""
    mxx, myy, mxy = _moments(as_images(images))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.maximum(mxx - mxy * mxy / myy, 0.0) / myy)


# --------------------------------------------------------------------------- the measurements

def measure(images, numerals=None) -> dict[str, np.ndarray]:
    """All measurements of a batch, ``{name: float64 [B]}`` (see the module's table).

    ``numerals`` (an int or one per image) names the numeral each image should show; it is
    needed only for ``print_likeness`` (NaN without it)."""
    x = as_images(images)
    b = len(x)
    if numerals is None:
        nums = np.zeros(b, np.int64)
        tpl = None
    else:
        nums = as_numerals(numerals, b)
        tpl = hershey.templates()[1:]
    out = skeleton_measures(x, nums, tpl)
    mxx, myy, mxy = _moments(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        sl = np.degrees(np.arctan(-mxy / myy))
        asp = np.sqrt(np.maximum(mxx - mxy * mxy / myy, 0.0) / myy)
    return {
        "slant": sl,
        "sharpness": out[:, 0],
        "print_likeness": np.exp(-out[:, 1]),
        "thickness": out[:, 2],
        "contrast": out[:, 3],
        "aspect": asp,
        "roundness": out[:, 4],
    }


def sharpness(images) -> np.ndarray:
    """Angularity of the written line, [0, 1] (see the module's table)."""
    return measure(images)["sharpness"]


def print_likeness(images, numerals) -> np.ndarray:
    """Closeness to the numeral's printed (Hershey) glyphs, (0, 1]."""
    return measure(images, numerals)["print_likeness"]


def thickness(images) -> np.ndarray:
    """Mean stroke width in px of the 28x28 image."""
    return measure(images)["thickness"]


def contrast(images) -> np.ndarray:
    """Thick-thin contrast: coefficient of variation of the stroke width, >= 0."""
    return measure(images)["contrast"]


def roundness(images) -> np.ndarray:
    """Isoperimetric quotient of the convex hull, (0, 1]."""
    return measure(images)["roundness"]


# --------------------------------------------------------------------------- in z units

@lru_cache(maxsize=1)
def reference_stats() -> ReferenceStats:
    """Measurement statistics of ordinary handwriting: the MNIST training split used by the
    oracles' legibility classifier (``stratified_split(mnist_5k(), 0.2, seed=0)[0]``)."""
    from sim.datasets import mnist_5k, stratified_split

    train = stratified_split(mnist_5k(), 0.2, seed=0)[0]
    return ReferenceStats.fit(measure(train.images, train.labels), train.labels)


DESCRIPTOR_CLIP = 5.0  # z units; an empty image (NaN) reads as this far out on every measurement


def descriptors(images, numerals) -> np.ndarray:
    """``[B, 7]`` float64: every measurement in z units of the numeral's MNIST digits (the
    order of ``NAMES``), clipped to +-DESCRIPTOR_CLIP, NaN -> +DESCRIPTOR_CLIP.  The feature
    vector of a descriptor-based preference model (``hitl.preference.DescriptorPreferenceLearner``);
    it says what is measured, not what any user wants."""
    x = as_images(images)
    nums = as_numerals(numerals, len(x))
    m = measure(x, nums)
    ref = reference_stats()
    z = np.stack([ref.standardise(k, m[k], nums) for k in NAMES], 1)
    return np.clip(np.nan_to_num(z, nan=DESCRIPTOR_CLIP), -DESCRIPTOR_CLIP, DESCRIPTOR_CLIP)

"""Image encoders pretrained on public handwriting (hitl.encoders): eigen-digits and the style
autoencoder, both image-only featurizers for a Bradley-Terry preference head."""
import cv2
import numpy as np
import pytest

from hitl.encoders import _mnist_components, eigendigits, style_autoencoder
from sim.datasets import mnist_5k, stratified_split


def test_eigendigits_are_orthonormal_directions_through_the_mean_digit():
    mean, v = _mnist_components(8)
    assert np.allclose(v @ v.T, np.eye(8), atol=1e-10)
    f = eigendigits(8)
    assert np.allclose(f(mean.reshape(1, 1, 28, 28)), 0.0, atol=1e-9)  # the mean digit sits at the origin
    with pytest.raises(ValueError, match="k must be in 1..784"):
        eigendigits(0)


@pytest.mark.slow
def test_the_style_autoencoder_keeps_stroke_thickness(tmp_path, monkeypatch):
    """Its code tells a digit drawn thick from the same digit drawn thin (a linear probe on
    held-out digits), the style a digit classifier is trained to ignore; and a second process
    reads the same code from the cache."""
    monkeypatch.setenv("WRITING_LAB_CACHE", str(tmp_path))
    from hitl import encoders

    encoders._cached_encoder.cache_clear()
    f = style_autoencoder(16)
    test = stratified_split(mnist_5k(), 0.2, seed=0)[1].images[:400, 0]
    kernel = np.ones((2, 2), np.uint8)
    thick = np.stack([cv2.dilate(x, kernel) for x in test])
    thin = np.stack([cv2.erode(x, kernel) for x in test])
    code = np.concatenate([f(thick), f(thin)])
    label = np.r_[np.ones(len(test)), np.zeros(len(test))]
    tr = np.r_[np.arange(200), len(test) + np.arange(200)]
    te = np.setdiff1d(np.arange(2 * len(test)), tr)
    x = np.c_[code, np.ones(len(code))]
    w = np.linalg.lstsq(x[tr], label[tr] * 2 - 1, rcond=None)[0]
    accuracy = ((x[te] @ w > 0) == label[te]).mean()
    # measured 0.90; chance is 0.5, and a code that kept no thickness would score about that: the
    # bound leaves room for another CPU's autoencoder
    assert accuracy > 0.75, accuracy
    assert list(tmp_path.glob("style-autoencoder-*.pt"))
    encoders._cached_encoder.cache_clear()
    assert np.array_equal(style_autoencoder(16)(thick), code[:len(test)])  # the cached encoder, bit for bit
    with pytest.raises(ValueError, match="k must be in 1..256"):
        style_autoencoder(0)

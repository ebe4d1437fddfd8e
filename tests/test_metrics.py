import numpy as np
import pytest
from scipy import linalg

from studies.metrics import fid, frechet_distance, kid


def test_equal_covariances_give_squared_mean_distance():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 5))
    cov = a.T @ a / 50
    m1, m2 = rng.normal(size=5), rng.normal(size=5)
    assert frechet_distance(m1, cov, m2, cov) == pytest.approx(np.sum((m1 - m2) ** 2), abs=1e-9)


def test_frechet_matches_closed_forms():
    # diagonal covariances: sum (sqrt(a) - sqrt(b))^2
    a, b = np.array([1.0, 4.0, 9.0]), np.array([4.0, 1.0, 1.0])
    d = frechet_distance(np.zeros(3), np.diag(a), np.ones(3), np.diag(b))
    assert d == pytest.approx(3 + np.sum((np.sqrt(a) - np.sqrt(b)) ** 2), abs=1e-12)
    # general: against scipy's sqrtm
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(40, 6)), rng.normal(size=(40, 6)) * 2
    c1, c2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    ref = np.trace(c1 + c2 - 2 * linalg.sqrtm(c1 @ c2).real)
    assert frechet_distance(np.zeros(6), c1, np.zeros(6), c2) == pytest.approx(ref, rel=1e-8)


def test_fid_requires_equal_counts_and_is_zero_on_itself():
    rng = np.random.default_rng(2)
    f = rng.normal(size=(100, 4))
    assert fid(f, f) == pytest.approx(0.0, abs=1e-8)
    with pytest.raises(ValueError, match="equal sample counts"):
        fid(f, f[:50])


def test_kid_near_zero_for_same_distribution_and_positive_otherwise():
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=(400, 8)), rng.normal(size=(400, 8)), rng.normal(1.0, 1.0, size=(400, 8))
    assert abs(kid(a, b)) < 0.05
    assert kid(a, c) > 10 * abs(kid(a, b))

import numpy as np
import pytest

from studies.divergence import fid_matrix, permutation_test, ratio


def test_ratio_and_permutation_test_detect_structure():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(4), 2)
    # users at distinct means, seeds of a user close together
    feats = [rng.normal(loc=3.0 * u, size=(200, 3)) for u in labels]
    m = fid_matrix(feats)
    inter, intra, r = ratio(m, labels)
    assert inter > 10 * intra and r > 10
    res = permutation_test([m, m], labels, n_perm=500, seed=1)
    assert res["p_value"] == pytest.approx(1 / 501) and res["ratio"] == pytest.approx(r)
    # no structure: every set from the same distribution -> no significance
    flat = fid_matrix([rng.normal(size=(200, 3)) for _ in labels])
    assert permutation_test([flat], labels, n_perm=500, seed=1)["p_value"] > 0.05


def test_fid_matrix_demands_equal_counts_and_two_seeds():
    with pytest.raises(ValueError, match="equal sample counts"):
        fid_matrix([np.zeros((10, 2)), np.zeros((12, 2))])
    with pytest.raises(ValueError, match="two sets"):
        permutation_test([np.zeros((3, 3))], np.array([0, 0, 1]))


def test_ratio_with_one_set_per_label_has_no_intra_distance():
    """One seed: every set has its own label, so the inter-label FID is the mean off-diagonal
    entry and the intra-label FID (and the ratio) are undefined, NaN, not infinite."""
    m = np.array([[0.0, 2.0, 4.0], [2.0, 0.0, 6.0], [4.0, 6.0, 0.0]])
    inter, intra, r = ratio(m, np.array([0, 1, 2]))
    assert inter == pytest.approx(4.0) and np.isnan(intra) and np.isnan(r)

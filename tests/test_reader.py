"""The independent reader (issue 16's readability ruler) and the variety measure."""
import numpy as np
import pytest

from sim.datasets import load_digits, stratified_split
from studies.metrics import mean_pairwise_distance, variety
from studies.reader import KnnReader, heldout_recall


@pytest.fixture(scope="module")
def split():
    return stratified_split(load_digits(), 0.2, seed=0)


def test_the_reader_reads_held_out_mnist_at_its_documented_ceiling():
    r = heldout_recall()
    assert r["all"] == pytest.approx(0.958, abs=5e-4)  # the figure in studies.reader's docstring
    assert min(v for k, v in r.items() if k != "all") > 0.88


def test_the_reader_reads_a_digit_as_itself_and_not_upside_down(split):
    train, test = split
    reader = KnnReader(train.images, train.labels)
    for d in (0, 3, 7):
        assert reader.readability(test.of(d), d) > 0.9
    noise = np.random.default_rng(0).random((200, 28, 28)).astype(np.float32)
    assert sum(reader.readability(noise, d) for d in range(10)) == pytest.approx(1.0)
    # a 3 turned upside down is no longer read as a 3
    assert reader.readability(test.of(3)[..., ::-1, ::-1], 3) < 0.5


def test_the_reader_rejects_what_it_cannot_read(split):
    train, _ = split
    reader = KnnReader(train.images[:50], train.labels[:50])
    with pytest.raises(ValueError, match="28x28"):
        reader(np.zeros((3, 32, 32)))
    with pytest.raises(ValueError, match="no images"):
        reader.readability(np.zeros((0, 28, 28)), 3)
    with pytest.raises(ValueError, match="k must lie"):
        KnnReader(train.images[:3], train.labels[:3], k=5)
    with pytest.raises(ValueError, match="labels"):
        KnnReader(train.images[:3], train.labels[:2])


def test_variety_is_zero_for_a_collapsed_set_and_one_for_the_same_distribution():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(500, 8)), rng.normal(size=(500, 8))
    assert variety(a, b) == pytest.approx(1.0, abs=0.03)
    assert variety(np.repeat(a[:1], 500, 0), b) == 0.0
    assert variety(0.5 * a, b) == pytest.approx(0.5, abs=0.02)  # distances scale with the spread
    # closed form on three points: sides 3, 4, 5
    assert mean_pairwise_distance(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="equal counts"):
        variety(a, b[:10])
    with pytest.raises(ValueError, match="at least two"):
        mean_pairwise_distance(a[:1])

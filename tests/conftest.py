import os

import numpy as np
import pytest

# trained judges (classifiers) are cached per test session in a private folder unless the
# caller points WRITING_LAB_CACHE somewhere on purpose
os.environ.setdefault("WRITING_LAB_CACHE", os.path.join(os.path.dirname(__file__), "..", ".cache", "writing-lab"))


@pytest.fixture(scope="session")
def mnist():
    from sim.datasets import mnist_5k

    return mnist_5k()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)

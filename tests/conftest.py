"""Session set-up and shared fixtures.  ``tests/`` is on ``sys.path`` through pytest's own
``pythonpath`` setting (pyproject.toml), so tests import ``tests_support`` directly; a test that
starts a Python process needing it passes ``PYTHONPATH`` to that process itself."""
import os

import numpy as np
import pytest

HERE = os.path.dirname(__file__)
# trained judges (classifiers) are cached in the repo's .cache unless the caller chose a folder
os.environ.setdefault("WRITING_LAB_CACHE", os.path.join(HERE, "..", ".cache", "writing-lab"))
# and the key that seals the tests' comparison logs there too, not in the user's ~/.config
os.environ.setdefault("WRITING_LAB_LOG_KEY", os.path.join(HERE, "..", ".cache", "writing-lab", "log.key"))
# one thread per process: on 2 shared cores, OpenMP's spinning threads slow small tensors ~10x
os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def mnist():
    from sim.datasets import mnist_5k

    return mnist_5k()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n``, ``--dist loadgroup``; pyproject's addopts) a test file runs on
    one worker, so its module fixtures are built once; files that start a local Ray cluster
    share the group ``ray`` (their own ``pytestmark``), so two clusters never start at once."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.path.name))
        # benchmarks and the thorough tests are slow too, so that `-m "not slow"` (which replaces
        # addopts' -m) keeps them out of the fast tier
        if item.get_closest_marker("benchmark") or item.get_closest_marker("thorough"):
            item.add_marker(pytest.mark.slow)

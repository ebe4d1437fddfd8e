"""The ``speed`` fixture: the reference op measured around a benchmark (see ``speed.py``)."""
import pytest

from benchmarks.speed import Speed


@pytest.fixture
def speed():
    return Speed()

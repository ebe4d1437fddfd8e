"""Oracle users' throughput (target: >= 2,000 answers/s including legibility classification).

    python -m pytest tests/benchmarks/test_bench_oracles.py -m benchmark -s

Every round judges fresh images (new trajectories through the fast writer), so neither the
perception cache nor the in-batch deduplication of identical images helps.
"""
import itertools

import numpy as np
import pytest

from hitl.feedback import Query
from oracles import legibility, load_panel, style
from sim.writers import FastWriter

pytestmark = pytest.mark.benchmark

_seeds = itertools.count(1)


def fresh_images(n: int) -> np.ndarray:
    """Glyph-like writing: a hand-made-looking 6-point stroke jittered per image."""
    rng = np.random.default_rng(next(_seeds))
    base = np.array([(6, 4, 2.5), (14, 4, 3), (22, 4, 3), (19, 11, 3), (16, 18, 3), (13, 25, 2.5)], np.float32)
    xi = base + rng.normal(0, [2.0, 2.0, 0.6], (n, 6, 3)).astype(np.float32)
    return FastWriter().write(np.clip(xi, [0, 0, 0.2], [28, 28, 5])).images


@pytest.fixture(scope="module")
def user():
    u = load_panel()[0]
    u.answer_batch([Query(fresh_images(1)[0], fresh_images(1)[0], u.name, 7)])  # load judge, compile
    return u


def test_answer_batch_throughput(benchmark, user):
    n = 2000

    def setup():
        left, right = fresh_images(n), fresh_images(n)
        qs = [Query(left[i], right[i], user.name, 7, 500, "bench", i % 10) for i in range(n)]
        return (qs,), {}

    benchmark.pedantic(user.answer_batch, setup=setup, rounds=5, iterations=1)
    rate = n / benchmark.stats.stats.mean
    benchmark.extra_info["answers_per_s"] = rate
    print(f"\nanswer_batch: {rate:,.0f} answers/s (2 fresh images per answer; legibility {legibility.judge().dtype})")


def test_style_measure_throughput(benchmark):
    style.measure(fresh_images(4), 7)

    def setup():
        return (fresh_images(4096), 7), {}

    benchmark.pedantic(style.measure, setup=setup, rounds=5, iterations=1)
    rate = 4096 / benchmark.stats.stats.mean
    benchmark.extra_info["images_per_s"] = rate
    print(f"\nstyle.measure: {rate:,.0f} images/s")


def test_legibility_throughput(benchmark):
    legibility.read(fresh_images(4), 7)

    def setup():
        return (fresh_images(4096), 7), {}

    benchmark.pedantic(legibility.read, setup=setup, rounds=5, iterations=1)
    rate = 4096 / benchmark.stats.stats.mean
    benchmark.extra_info["images_per_s"] = rate
    print(f"\nlegibility.read: {rate:,.0f} images/s ({legibility.judge().dtype})")

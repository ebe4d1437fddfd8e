"""Oracle users' throughput (target: >= 2,000 answers/s including legibility classification).

    python -m pytest tests/benchmarks/test_bench_oracles.py -m benchmark -n 0 -s

Every round judges fresh images (new trajectories through the fast writer), so neither the
perception cache nor the in-batch deduplication of identical images helps.  Timed in CPU time
and held against the reference op of ``speed.py``: each target is for one core of DESIGN.md's
machine, scaled by the reference speed measured in the same run.
"""
import itertools
import time

import numpy as np
import pytest

from hitl.feedback import Query
from oracles import legibility, load_panel, style
from sim.fast_writer import FastWriter

pytestmark = pytest.mark.benchmark(timer=time.process_time)

ANSWERS_TARGET = 2_000  # answers per second per core, legibility included (the stated target)
# No target was stated for the two parts; these sit about 1.5x below what the landed code does
# here (images per CPU second, best round, scaled to the reference core): style.measure
# 12,000-12,600; legibility.read 14,500-16,800 under bfloat16 autocast (this CPU has AMX-BF16),
# 7,200-7,900 in float32 (WRITING_LAB_LEGIBILITY_PRECISION=float32: CPUs without bfloat16).
MEASURE_TARGET = 8_000  # images per second per core
LEGIBILITY_TARGET = {"bfloat16": 10_000, "float32": 5_000}  # images per second per core, by precision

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


def test_answer_batch_throughput(benchmark, speed, user):
    n = 2000

    def setup():
        left, right = fresh_images(n), fresh_images(n)
        qs = [Query(left[i], right[i], user.name, 7, 500, "bench", i % 10) for i in range(n)]
        return (qs,), {}

    # 7 rounds: a round's CPU time varies up to 1.6x here (0.66-1.08 s, with ~150k page faults
    # each), and the best round is the one least disturbed: CPU time only grows with interference
    benchmark.pedantic(user.answer_batch, setup=setup, rounds=7, iterations=1)
    rate = n / benchmark.stats.stats.min
    speed.check(benchmark, f"answer_batch (2 fresh images per answer; legibility {legibility.judge().dtype})",
                rate, ANSWERS_TARGET, "answers")


def test_style_measure_throughput(benchmark, speed):
    style.measure(fresh_images(4), 7)

    def setup():
        return (fresh_images(4096), 7), {}

    benchmark.pedantic(style.measure, setup=setup, rounds=5, iterations=1)
    rate = 4096 / benchmark.stats.stats.min
    speed.check(benchmark, "style.measure", rate, MEASURE_TARGET, "images")


def test_legibility_throughput(benchmark, speed):
    legibility.read(fresh_images(4), 7)

    def setup():
        return (fresh_images(4096), 7), {}

    benchmark.pedantic(legibility.read, setup=setup, rounds=5, iterations=1)
    rate = 4096 / benchmark.stats.stats.min
    dtype = legibility.judge().dtype
    speed.check(benchmark, f"legibility.read ({dtype})", rate, LEGIBILITY_TARGET[dtype], "images")

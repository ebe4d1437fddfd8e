"""Fast writer throughput (target: >= 50,000 numerals/s per core at 28x28 output).

    python -m pytest tests/benchmarks/test_bench_fast_writer.py -m benchmark -n 0

Timed in CPU time and held against the reference op of ``speed.py`` (the target is for one
core of DESIGN.md's machine, scaled by the reference speed measured in the same run).
"""
import time

import numpy as np
import pytest

from sim.fast_writer import FastWriter

pytestmark = pytest.mark.benchmark(timer=time.process_time)

TARGET = 50_000  # numerals per second per core


@pytest.mark.parametrize("batch", [64, 4096])
def test_fast_writer_throughput(benchmark, speed, batch):
    rng = np.random.default_rng(0)
    xi = np.concatenate([rng.uniform(2, 26, (batch, 6, 2)), rng.uniform(0, 5, (batch, 6, 1))], -1).astype(np.float32)
    w = FastWriter()
    w.write(xi[:2])  # compile
    benchmark(w.write, xi)
    rate = batch / benchmark.stats.stats.min  # the best round: CPU time only grows with interference
    speed.check(benchmark, f"fast writer, batch {batch}", rate, TARGET, "numerals")

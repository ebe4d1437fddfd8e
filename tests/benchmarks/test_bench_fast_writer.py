"""Fast writer throughput (target: >= 50,000 numerals/s per core at 28x28 output).

    python -m pytest tests/benchmarks/test_bench_fast_writer.py -m benchmark
"""
import numpy as np
import pytest

from sim.writers import FastWriter

pytestmark = pytest.mark.benchmark


@pytest.mark.parametrize("batch", [64, 4096])
def test_fast_writer_throughput(benchmark, batch):
    rng = np.random.default_rng(0)
    xi = np.concatenate([rng.uniform(2, 26, (batch, 6, 2)), rng.uniform(0, 5, (batch, 6, 1))], -1).astype(np.float32)
    w = FastWriter()
    w.write(xi[:2])  # compile
    benchmark(w.write, xi)
    rate = batch / benchmark.stats.stats.mean
    benchmark.extra_info["numerals_per_s"] = rate
    print(f"\nfast writer, batch {batch}: {rate:,.0f} numerals/s (one core)")

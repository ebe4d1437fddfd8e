"""Arm writer throughput (target: >= 250 numerals/s per core with the arm).

    python -m pytest tests/benchmarks/test_bench_arm.py -m benchmark -s

One arm in this process (each of the three arms), and a ``MultiSyncCollector`` with two arm
workers (one pybullet arm per worker process) feeding batches of ``WritingEnv(writer="arm")``.
"""
import functools

import pytest

from sim.arm import ARMS, ArmWriter, random_trajectories

pytestmark = pytest.mark.benchmark


@pytest.mark.parametrize("arm", ARMS)
def test_one_arm_numerals_per_second(benchmark, arm):
    w = ArmWriter(arm=arm)
    xi = random_trajectories(64, seed=0)
    w.write(xi[:2])  # compile the ink and W(.) kernels
    benchmark.pedantic(w.write, args=(xi,), rounds=5, iterations=1, warmup_rounds=1)
    rate = len(xi) / benchmark.stats.stats.mean
    benchmark.extra_info["numerals_per_s"] = rate
    print(f"\none {arm} arm: {rate:,.0f} numerals/s ({1e3 / rate:.2f} ms per numeral)")
    w.close()


@pytest.mark.filterwarnings("ignore:SharedMemWeightSyncScheme:FutureWarning")
def test_multisync_collector_two_arm_workers_numerals_per_second(benchmark):
    from torchrl.collectors import MultiSyncCollector

    from sim.env import WritingEnv
    from test_collectors import trajectory_policy  # tests/ is on sys.path (pytest, conftest)

    env_batch, steps = 32, 2
    factory = functools.partial(WritingEnv, writer="arm", batch_size=env_batch)
    frames = 2 * env_batch * steps  # numerals per collected batch, both workers together
    c = MultiSyncCollector([factory, factory], trajectory_policy(), frames_per_batch=frames, total_frames=-1,
                           cat_results="stack", auto_register_policy_transforms=False)
    it = iter(c)
    try:
        next(it)  # workers started and warm
        benchmark.pedantic(lambda: next(it), rounds=6, iterations=1, warmup_rounds=1)
    finally:
        c.shutdown()
    rate = frames / benchmark.stats.stats.mean
    benchmark.extra_info["numerals_per_s"] = rate
    print(f"\nMultiSyncCollector, 2 arm workers: {rate:,.0f} numerals/s")

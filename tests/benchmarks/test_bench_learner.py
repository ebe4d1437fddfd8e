"""The learner's hot parts against their arithmetic floor (``studies.bench.floor``), measured
in the same process, in CPU time: a regression in any of them shows as a ratio.

    python -m pytest tests/benchmarks/test_bench_learner.py -m benchmark -n 0 -s

Each bound is the ratio this code reached here (noted beside it, best round, 2-core Xeon with
AVX-512, with three other jobs on the two cores) with room; the
floors are measured in the test itself, so a slower core moves both sides.  Contention does
not move them alike (a matrix product and a small convolution share a busy core differently):
the bounds catch a lost formulation (channels-first layout 2.5x, im2col 5x, a pair computed
per draw 2x), not a 10% drift; ``python -m studies.bench`` reports the exact ratios.  "peak": the
FLOPs at a large matrix product's rate; "size": each layer's product at the rate MKL reaches at
that layer's own shape.
"""
import time

import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from hitl.networks import ConvCritic
from hitl.preference import PreferenceLearner
from studies.bench.floor import CRITIC, floor_of, peak_rate
from studies.bench.timing import iteration_floors

pytestmark = pytest.mark.benchmark(timer=time.process_time)

STACK = 110  # runs in one of the study's training groups


@pytest.fixture
def peak():
    torch.set_num_threads(1)
    return peak_rate()


def _report(benchmark, what, measured, floor):
    ratios = {"vs_peak": measured / floor.peak_s, "vs_size": measured / floor.size_s}
    benchmark.extra_info.update(measured_s=measured, peak_floor_s=floor.peak_s, size_floor_s=floor.size_s, **ratios)
    print(f"\n{what}: {measured * 1e3:.1f} CPU ms, floor {floor.peak_s * 1e3:.1f} (peak) / {floor.size_s * 1e3:.1f} "
          f"(size) ms: {ratios['vs_peak']:.2f} x peak, {ratios['vs_size']:.2f} x size")
    return ratios


@pytest.mark.parametrize("runs, peak_bound, size_bound", [
    (STACK, 9.0, 2.0),  # measured 4.7-4.9 x peak with the machine quieter, 7.5 x peak and 1.5 x size busy
    (1, 14.0, 12.0),  # one run: measured 10 x peak, 8.3 x size
])
def test_critic_forward_backward(benchmark, peak, runs, peak_bound, size_bound):
    """One D step's critic work: forward + backward of the stacked critic on 64 images per run."""
    net = ConvCritic(list(range(runs)), "D")
    x = torch.rand(runs, 64, 1, 28, 28, generator=torch.Generator().manual_seed(0))

    def step():
        for p in net.parameters():
            p.grad = None
        net(x).sum().backward()
    benchmark.pedantic(step, rounds=7 if runs > 1 else 50, iterations=1, warmup_rounds=1)
    r = _report(benchmark, f"critic fwd+bwd, {runs} runs", benchmark.stats.stats.min,
                floor_of(CRITIC, runs, 64, True, peak))
    assert r["vs_peak"] <= peak_bound and r["vs_size"] <= size_bound, r


def test_h_training_computes_each_distinct_pair_once(benchmark, peak):
    """H's 20 steps on minibatches of 32 pairs drawn from 10 answers (the first round: about
    9.7 distinct) cost a fraction of the steps on 290 answers (about 30.4 distinct); computing
    every draw would make them cost the same."""
    rng = np.random.default_rng(0)
    images = rng.random((64, 1, 28, 28), dtype=np.float32)

    def learner(n):
        h = PreferenceLearner(list(range(20)), ensemble=3)
        for p in range(20):
            for a, b in rng.integers(0, 64, (n, 2)):
                h.add(p, images[a], images[b], float(rng.choice([0.0, 0.5, 1.0])))
        h.fit(1, 32, torch.Generator().manual_seed(0))
        return h

    few, many = learner(10), learner(290)

    def cpu(h):
        t = time.process_time()
        h.fit(20, 32, torch.Generator().manual_seed(1))
        return time.process_time() - t
    benchmark.pedantic(lambda: few.fit(20, 32, torch.Generator().manual_seed(1)), rounds=3, iterations=1)
    ratio = min(cpu(few) for _ in range(3)) / min(cpu(many) for _ in range(3))
    benchmark.extra_info["few_over_many"] = ratio
    print(f"\nH's training on 10 answers / on 290: {ratio:.2f} (distinct pairs 9.7 / 30.4 = 0.32)")
    assert ratio <= 0.6, ratio  # measured 0.45


@pytest.fixture(scope="module")
def stack_algo():
    from hitl.train import Algorithm2
    from oracles import load_panel
    from studies.ten_users.config import StudyConfig
    from studies.ten_users.plan import plan_runs, split_groups

    panel = load_panel()
    group = split_groups(plan_runs(StudyConfig(), [u.name for u in panel]), 2)[0]
    algo = Algorithm2(group, {u.name: u for u in panel}, HitlConfig())
    algo.step(0)
    yield algo
    algo.close()


def test_regular_iteration_of_a_training_group(benchmark, peak, stack_algo):
    """One iteration (i <= H) of the study's first group of 110 runs against its floor."""
    it = iter(range(1, 10_000))
    benchmark.pedantic(lambda: stack_algo.step(next(it)), rounds=5, iterations=1)
    cfg = stack_algo.cfg
    floors = iteration_floors(cfg, stack_algo.R, len(stack_algo.pref_idx), after_h=False, peak=peak)
    total = floors["collect"] + floors["discriminator"] + floors["reward"] + floors["generator"]
    r = _report(benchmark, f"iteration i <= H, {stack_algo.R} runs", benchmark.stats.stats.min, total)
    assert r["vs_peak"] <= 11.0 and r["vs_size"] <= 2.5, r  # measured 9.0 x peak, 1.9 x size busy


def test_collector_costs_little_above_the_env(benchmark, stack_algo):
    """TorchRL's collector (its buffer handed back, no trajectory ids) against the env's own
    reset + policy + step, for the 110-run group's batch of 7,040 numerals."""
    env, policy = stack_algo.env, stack_algo.policy

    def direct():
        return env.step(policy(env.reset()))
    c = min(_cpu(lambda: stack_algo._collect(1)) for _ in range(5))
    d = min(_cpu(direct) for _ in range(5))
    benchmark.pedantic(lambda: stack_algo._collect(1), rounds=3, iterations=1)
    benchmark.extra_info["collector_over_direct"] = c / d
    print(f"\ncollector {c * 1e3:.1f} ms / direct {d * 1e3:.1f} ms = {c / d:.2f}")
    assert c / d <= 1.35, (c, d)  # measured 1.10-1.20


def _cpu(fn):
    t = time.process_time()
    fn()
    return time.process_time() - t

"""The speed report's arithmetic floor (``studies.bench``): the FLOPs it counts layer by layer
are the FLOPs torch's own counter sees in a real step of Algorithm 2 (one run, so that no
grouped convolution meets the counter's blind spot for groups in the backward pass); the
products behind them are the layers' own; the critic's formulations agree."""
import pytest
import torch

from hitl.config import HitlConfig
from hitl.runs import RunSpec
from hitl.train import Algorithm2
from studies.bench import counted_step_flops
from studies.bench.floor import CRITIC, fwd_bwd_flops, layer_flops, products
from studies.bench.formulations import candidates
from studies.bench.timing import iteration_floors, round_floors, schedule
from tests_support import InkRater


@pytest.mark.parametrize("preference, cfg", [
    (True, HitlConfig()),
    (True, HitlConfig(N=32, d_steps=3, d_batch=16, N_p=4, z_dim=6)),
    (False, HitlConfig(N=16, K=4)),
    (True, HitlConfig(alpha="paper")),  # eq. 13: alpha > 0 from i = 1, so H scores the writing
])
@pytest.mark.slow
def test_floor_flops_are_the_flops_torch_counts(preference, cfg):
    spec = RunSpec("ink/4" if preference else "nopref/4", 4, user="ink" if preference else "", preference=preference)
    algo = Algorithm2([spec], {"ink": InkRater()} if preference else {}, cfg)
    try:
        algo.step(0)
        counted = counted_step_flops(algo, 1)  # a regular iteration (i <= H)
    finally:
        algo.close()
    parts = iteration_floors(cfg, 1, int(preference), after_h=False, peak=1e12)
    assert counted == sum(f.flops for f in parts.values())


def test_the_products_of_a_pass_are_its_flops():
    # forward: 2 M K N per layer and image; backward adds the weights' gradient of every layer
    # and the input's of all but the first
    assert sum(p.flops for p in products(CRITIC, 3, 5, backward=False)) == 3 * 5 * sum(layer_flops(CRITIC))
    assert sum(p.flops for p in products(CRITIC, 3, 5, backward=True)) == 3 * 5 * fwd_bwd_flops(CRITIC)
    conv1 = products(CRITIC, 2, 4, backward=True)[:2]
    assert [(p.m, p.k, p.n) for p in conv1] == [(4 * 196, 25, 10), (25, 4 * 196, 10)]


@pytest.mark.slow
def test_h_training_floor_counts_distinct_pairs():
    cfg = HitlConfig()
    # with 10 answers and 32 draws about 9.6 distinct pairs are computed, not 32
    few, many = (round_floors(cfg, 1, n, peak=1e12)["fit"].flops for n in (10, 10_000))
    per_image = cfg.h_steps * cfg.ensemble * fwd_bwd_flops(CRITIC)
    assert few == per_image * round(2 * 10 * (1 - 0.9 ** 32))
    assert many == per_image * round(2 * 10_000 * (1 - (1 - 1e-4) ** 32))
    assert schedule(cfg) == {"before_h": 501, "after_h": 270, "rounds": 29}


def test_critic_formulations_compute_the_same_function():
    from hitl.networks import ConvCritic

    net = ConvCritic(list(range(10)), "D")
    x = torch.rand(10, 6, 1, 28, 28, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        ref = net(x)
        for name, f in candidates(10).items():
            torch.testing.assert_close(f(net, x), ref, rtol=1e-5, atol=1e-5, msg=name)


def test_the_evaluation_is_timed_on_what_a_study_evaluates():
    """time_evaluation runs the study's evaluate and write_report on placeholder metadata shaped
    as load_results gives it (a key the evaluation reads and the bench does not supply would fail
    here, as h_accuracy_decided once did in ``python -m studies.bench``)."""
    import numpy as np

    from oracles import load_panel
    from sim.calibration import random_trajectories
    from sim.fast_writer import FastWriter
    from studies.bench.timing import time_evaluation
    from studies.ten_users.config import StudyConfig
    from studies.ten_users.plan import plan_runs

    study = StudyConfig(users="Ada,Gus", numerals="3", seeds="0,1", samples=32, permutations=50,
                        efficiency_users=1, efficiency_rounds=2)
    cfg = HitlConfig(T=20, H=10, N=16, K=4)  # the efficiency rounds show N of half a pool of 32
    panel = [u for u in load_panel() if u.name in ("Ada", "Gus")]
    runs = plan_runs(study, [u.name for u in panel])
    imgs = FastWriter().write(random_trajectories(study.samples * len(runs), seed=2)).images
    imgs = imgs.reshape(len(runs), study.samples, 1, 28, 28)
    index = {s.run: k for k, s in enumerate(runs)}
    out = time_evaluation(study, cfg, panel, runs, lambda run: np.asarray(imgs[index[run]], np.float32))
    assert out["evaluation_s"] > 0 and out["report_s"] > 0

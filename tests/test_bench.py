"""The speed report's arithmetic floor: the FLOPs counted layer by layer in ``studies.bench``
are the FLOPs torch's own counter sees in a real step of Algorithm 2 (one run, so that no
grouped convolution meets the counter's blind spot for groups in the backward pass)."""
import pytest

from hitl.config import HitlConfig
from hitl.runs import RunSpec
from hitl.train import Algorithm2
from studies.bench import counted_step_flops, iteration_flops
from tests_support import InkRater


@pytest.mark.parametrize("preference, cfg", [
    (True, HitlConfig()),
    (True, HitlConfig(N=32, d_steps=3, d_batch=16, N_p=4, z_dim=6)),
    (False, HitlConfig(N=16, K=4)),
    (True, HitlConfig(alpha="paper")),  # eq. 13: alpha > 0 from i = 1, so H scores the writing
])
def test_floor_flops_are_the_flops_torch_counts(preference, cfg):
    spec = RunSpec("ink/4" if preference else "nopref/4", 4, user="ink" if preference else "", preference=preference)
    algo = Algorithm2([spec], {"ink": InkRater()} if preference else {}, cfg)
    try:
        algo.step(0)
        counted = counted_step_flops(algo, 1)  # a regular iteration (i <= H)
    finally:
        algo.close()
    parts = iteration_flops(cfg, preference)
    assert counted == sum(v for k, v in parts.items() if not k.startswith("_"))

"""The writing world under TorchRL: env specs for both writers, ``Collector`` with the fast
batched env, ``MultiSyncCollector`` with one pybullet arm per worker process (``spawn``)."""
import functools

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs.utils import check_env_specs

from sim.arm import ArmWriter
from sim.env import WritingEnv
from sim.fast_writer import FastWriter

B = 4  # numerals per env step

# factories, not envs: each worker process builds its own arm (an ArmWriter cannot be pickled)
fast_env = functools.partial(WritingEnv, writer="fast", batch_size=B, numerals=[1, 4, 7, 9])
arm_env = functools.partial(WritingEnv, writer="arm", batch_size=B, numerals=[1, 4, 7, 9])


def trajectory_policy(seed: int = 0) -> TensorDictModule:
    """A fixed stand-in for G: noise ``z`` -> a valid trajectory, pen always down."""
    torch.manual_seed(seed)
    scale = nn.Linear(18, 18)
    high = torch.tensor([28.0, 28.0, 5.0]).repeat(6)
    with torch.no_grad():
        scale.weight.copy_(torch.diag(0.8 * high))
        scale.bias.copy_(0.1 * high)
    net = nn.Sequential(nn.Linear(10, 18), nn.Sigmoid(), scale, nn.Unflatten(-1, (6, 3)))
    return TensorDictModule(net, in_keys=["z"], out_keys=["action"])


@pytest.mark.parametrize("writer, kwargs", [("fast", {}), ("arm", {}),
                                            ("arm", dict(n_points=2, writer_kwargs=dict(arm="three_dof")))])
def test_check_env_specs_passes_for_both_writers(writer, kwargs):
    env = WritingEnv(writer=writer, batch_size=3, numerals=5, seed=1, **kwargs)
    try:
        check_env_specs(env)
        td = env.rand_step(env.reset())
        assert td["next", "tip_path"].shape == (3, env.path_len, 3)
        assert td["next", "reached"].shape == (3, kwargs.get("n_points", 6))
    finally:
        env.close()


def test_arm_env_closes_its_arm_and_seeds_it():
    env = arm_env(seed=3, writer_kwargs=dict(servo_noise=0.001))
    writer = env.writer
    assert writer.seed == 3
    env.set_seed(11)
    assert writer.seed == 11
    env.close()
    assert writer.client is None


def _collect(collector, n_batches):
    out = []
    try:
        for i, td in enumerate(collector):
            out.append(td.clone())
            if i + 1 == n_batches:
                break
    finally:
        collector.shutdown()  # no worker outlives the test
    return out


def test_fast_collector_is_batched_and_reproducible():
    def run(seed):
        c = Collector(fast_env, trajectory_policy(), frames_per_batch=2 * B, total_frames=6 * B,
                      auto_register_policy_transforms=False)
        c.set_seed(seed)
        return _collect(c, 3)

    a, b, other = run(0), run(0), run(1)
    writer = FastWriter()
    for td, td2, td3 in zip(a, b, other):
        assert td.batch_size == (B, 2)  # env batch, then time
        assert torch.equal(td["z"], td2["z"]) and torch.equal(td["next", "image"], td2["next", "image"])
        assert not torch.equal(td["z"], td3["z"])
        assert td["numeral"][:, 0].tolist() == [1, 4, 7, 9]
        # what was collected is what the writer writes for that action
        act = td["action"].reshape(-1, 6, 3).numpy()
        np.testing.assert_array_equal(writer.write(act).images, td["next", "image"].reshape(-1, 1, 28, 28).numpy())


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:SharedMemWeightSyncScheme:FutureWarning")
def test_multisync_collector_with_two_arm_workers_matches_a_single_arm():
    multi = MultiSyncCollector([arm_env, arm_env], trajectory_policy(), frames_per_batch=4 * B,
                               total_frames=8 * B, cat_results="stack", auto_register_policy_transforms=False)
    multi.set_seed(5)
    collected = _collect(multi, 2)
    single = ArmWriter()
    try:
        for td in collected:
            assert td.batch_size == (2, B, 2)  # workers, env batch, time
            assert not torch.equal(td["z"][0], td["z"][1])  # the two workers are seeded apart
            act = td["action"].reshape(-1, 6, 3).numpy()
            res = single.write(act)  # one arm in this process writes the same images
            np.testing.assert_array_equal(res.images, td["next", "image"].reshape(-1, 1, 28, 28).numpy())
            np.testing.assert_array_equal(res.tip_paths, td["next", "tip_path"].reshape(len(act), -1, 3).numpy())
            assert td["next", "reached"].all() and not td["next", "empty"].any()
    finally:
        single.close()
    # seeds make collection reproducible: worker i collects exactly what one arm env collects in
    # this process when seeded as the multi collector seeds worker i (5, then the seed after it)
    seed = 5
    for worker in range(2):
        c = Collector(arm_env, trajectory_policy(), frames_per_batch=2 * B, total_frames=4 * B,
                      auto_register_policy_transforms=False)
        next_seed = c.set_seed(seed)
        c.reset()
        mine = _collect(c, 2)
        for td, td_single in zip(collected, mine):
            assert torch.equal(td["z"][worker], td_single["z"])
            assert torch.equal(td["action"][worker], td_single["action"])
            assert torch.equal(td["next", "image"][worker], td_single["next", "image"])
        seed = next_seed

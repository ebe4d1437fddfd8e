"""Arm collection at scale: TorchRL's RayCollector of two pybullet arm workers (a local 2-CPU Ray
cluster) feeding Algorithm 2.  What it guarantees: the workers write exactly what an arm in this
process writes for the same actions, they run the learner's current G every iteration, and the
same seed (and number of workers) gives the same numbers."""
import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from hitl.distributed import RayArmAlgorithm2
from hitl.runs import RunSpec
from sim.arm import ArmWriter
from tests_support import InkRater, train_recording_batches

# a local Ray cluster: never two at once on one machine (test workers share this file's group, conftest)
pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.slow]

CFG = HitlConfig(T=4, H=1, S=2, K=2, N=8, d_batch=4, h_steps=2, writer="arm", seed=3)
SPECS = [RunSpec("ink/1", 1, user="ink", seed=0), RunSpec("nopref/7", 7, preference=False, seed=0)]


@pytest.fixture(scope="module")
def cluster():
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def _train():
    """Train CFG.T iterations with 2 arm workers; record each batch and the G that wrote it."""
    return train_recording_batches(RayArmAlgorithm2(SPECS, {"ink": InkRater()}, CFG, num_workers=2))


@pytest.fixture(scope="module")
def trained(cluster):
    return _train()


def test_arm_workers_write_what_one_arm_writes_with_the_current_policy(trained):
    algo, record = trained
    assert len(record) == CFG.T and len(algo.history) == CFG.T
    assert any("h_accuracy" in h for h in algo.history)  # the preference rounds ran on these batches
    arm = ArmWriter()
    try:
        for g, batch in record:
            R, N = len(SPECS), CFG.N
            assert batch["z"].shape == (R, N, CFG.z_dim) and batch["action"].shape == (R, N, CFG.N_p, 3)
            assert batch["next", "image"].shape == (R, N, 1, 28, 28)
            res = arm.write(batch["action"].reshape(-1, CFG.N_p, 3).numpy())
            np.testing.assert_array_equal(res.images, batch["next", "image"].reshape(-1, 1, 28, 28).numpy())
            # each row was written under its own run's G, as it stood at that iteration
            torch.testing.assert_close(batch["loc"], g(batch["z"]).detach())
    finally:
        arm.close()
    # G changed from iteration to iteration, so stale weights on a worker would have shown
    first, last = record[0][0], record[-1][0]
    assert not torch.equal(first.layers[-1].weight, last.layers[-1].weight)
    z = record[0][1]["z"]
    assert not torch.equal(z[:, : CFG.N // 2], z[:, CFG.N // 2:])  # the two workers draw apart


def test_same_seed_same_numbers(trained):
    algo, record = trained
    again, record2 = _train()
    for (_, a), (_, b) in zip(record, record2):
        for key in ("z", "action", ("next", "image")):
            assert torch.equal(a[key], b[key]), key
    assert again.history == algo.history


def test_writer_must_be_the_arm():
    with pytest.raises(ValueError, match="arm workers"):
        RayArmAlgorithm2(SPECS, {"ink": InkRater()}, HitlConfig(T=4, H=1, S=2, K=2, N=8, d_batch=4))
    with pytest.raises(ValueError, match="split evenly"):
        RayArmAlgorithm2(SPECS, {"ink": InkRater()}, CFG, num_workers=3)

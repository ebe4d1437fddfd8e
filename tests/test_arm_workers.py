"""Arm collection on this machine: TorchRL's MultiSyncCollector of two pybullet arm worker
processes feeding Algorithm 2 (``hitl.distributed.LocalArmAlgorithm2``; no Ray).  What it
guarantees, as the Ray workers do (``test_distributed.py``): the workers write exactly what an
arm in this process writes for the same actions, they run the learner's current G every
iteration, and the same seed (and number of workers) gives the same numbers."""
import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from hitl.distributed import LocalArmAlgorithm2
from hitl.runs import RunSpec
from sim.arm import ArmWriter
from tests_support import InkRater, train_recording_batches

CFG = HitlConfig(T=4, H=1, S=2, K=2, N=8, d_batch=4, h_steps=2, writer="arm", seed=3)
SPECS = [RunSpec("ink/1", 1, user="ink", seed=0), RunSpec("nopref/7", 7, preference=False, seed=0)]

pytestmark = [pytest.mark.filterwarnings("ignore:SharedMemWeightSyncScheme:FutureWarning"), pytest.mark.slow]


def _train(cfg=CFG, num_workers=2):
    """Train cfg.T iterations with the local arm workers; record each batch and the G that wrote it."""
    return train_recording_batches(LocalArmAlgorithm2(SPECS, {"ink": InkRater()}, cfg, num_workers=num_workers))


@pytest.fixture(scope="module")
def trained():
    return _train()


def test_local_arm_workers_write_what_one_arm_writes_with_the_current_policy(trained):
    algo, record = trained
    assert len(record) == CFG.T and len(algo.history) == CFG.T
    assert any("h_accuracy" in h for h in algo.history)  # the preference rounds ran on these batches
    arm = ArmWriter()
    try:
        for g, batch in record:
            R, N = len(SPECS), CFG.N
            assert batch["z"].shape == (R, N, CFG.z_dim) and batch["action"].shape == (R, N, CFG.N_p, 3)
            res = arm.write(batch["action"].reshape(-1, CFG.N_p, 3).numpy())
            np.testing.assert_array_equal(res.images, batch["next", "image"].reshape(-1, 1, 28, 28).numpy())
            # each row was written under its own run's G, as it stood at that iteration
            torch.testing.assert_close(batch["loc"], g(batch["z"]).detach())
    finally:
        arm.close()
    first, last = record[0][0], record[-1][0]
    assert not torch.equal(first.layers[-1].weight, last.layers[-1].weight)  # stale weights would show
    z = record[0][1]["z"]
    assert not torch.equal(z[:, : CFG.N // 2], z[:, CFG.N // 2:])  # the two workers draw apart
    assert not torch.equal(record[0][1]["z"], record[1][1]["z"])  # and anew every iteration


def test_same_seed_same_numbers_and_a_resumed_run_retraces_them(trained, tmp_path):
    algo, record = trained
    again, record2 = _train()
    for (_, a), (_, b) in zip(record, record2):
        for key in ("z", "action", ("next", "image")):
            assert torch.equal(a[key], b[key]), key
    assert again.history == algo.history
    # stopped after 2 iterations and resumed in a new object (new workers): the same numbers
    cfg = HitlConfig(**{**CFG.__dict__, "checkpoint_every": 2})
    first = LocalArmAlgorithm2(SPECS, {"ink": InkRater()}, cfg, out_dir=tmp_path, num_workers=2)
    try:
        first.train(until=2)
    finally:
        first.close()
    resumed = LocalArmAlgorithm2(SPECS, {"ink": InkRater()}, cfg, out_dir=tmp_path, num_workers=2)
    try:
        assert resumed.iteration == 2
        resumed.train()
    finally:
        resumed.close()
    assert resumed.history == algo.history
    assert all(torch.equal(v, algo.G.state_dict()[k]) for k, v in resumed.G.state_dict().items())


def test_the_writer_must_be_the_arm_and_the_batch_split_evenly():
    with pytest.raises(ValueError, match="arm workers"):
        LocalArmAlgorithm2(SPECS, {"ink": InkRater()}, HitlConfig(T=4, H=1, S=2, K=2, N=8, d_batch=4))
    with pytest.raises(ValueError, match="split evenly"):
        LocalArmAlgorithm2(SPECS, {"ink": InkRater()}, CFG, num_workers=3)


def test_arm_workers_feed_the_study_through_a_multisync_collector(tmp_path):
    """--writer arm --arm-workers 2 (no --ray): each group's learner is fed by two arm worker
    processes of this machine; the study runs to its report, and again to the same findings."""
    import json

    from studies.ten_users.cli import run_study
    from studies.ten_users.config import StudyConfig

    def without_timings(f):  # costs are not findings
        return json.dumps({k: v for k, v in f.items() if k not in ("wall_seconds", "cpu_seconds", "cost")},
                          sort_keys=True, default=float)

    cfg = HitlConfig(T=6, H=2, S=2, K=2, N=8, d_batch=4, h_steps=1)

    def study(out):
        return run_study(StudyConfig(out=str(out), users="Ada", numerals="1", seeds="0,1", samples=16, groups=1,
                                     writer="arm", arm_workers=2, efficiency_users=0, permutations=10,
                                     progress=False), cfg)

    f = study(tmp_path / "a")
    assert f["answers"] == {"Ada/1/s0": cfg.queries_per_run, "Ada/1/s1": cfg.queries_per_run}
    assert np.isfinite(f["table3"]["Ada/1"]) and np.isfinite(f["table3"]["nopref/1"])
    assert (tmp_path / "a" / "report.md").exists()
    assert without_timings(study(tmp_path / "b")) == without_timings(f)
    with pytest.raises(Exception, match="arm_workers needs --writer arm"):
        StudyConfig(arm_workers=2)

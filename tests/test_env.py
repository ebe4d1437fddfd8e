import torch
from torchrl.envs.utils import check_env_specs

from sim.env import WritingEnv


def test_fast_env_passes_check_env_specs():
    check_env_specs(WritingEnv(batch_size=8, numerals=3, seed=0))


def test_env_step_writes_the_action_and_seeds_reproduce():
    env = WritingEnv(batch_size=4, numerals=[0, 1, 2, 3], seed=5)
    td = env.reset()
    assert td["numeral"].tolist() == [0, 1, 2, 3]
    td["action"] = torch.tensor([[[6.0, 6, 3], [20, 6, 3], [20, 20, 3], [6, 20, 3], [6, 6, 3],
                                  [6, 6, 3]]]).expand(4, 6, 3)
    out = env.step(td)["next"]
    assert out["image"].shape == (4, 1, 28, 28) and not out["empty"].any()
    assert torch.equal(out["image"][0], out["image"][3])
    assert out["done"].all()
    z1 = WritingEnv(batch_size=4, seed=5).reset()["z"]
    assert torch.equal(z1, td["z"])

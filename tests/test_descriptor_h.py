"""The descriptor preference model (``hitl.preference.DescriptorPreferenceLearner``): eq. 2
plus L2 solved exactly, a learnable taste recovered from noisy answers, active selection and
checkpoints on the same interface as the CNN."""
import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from hitl.preference import DescriptorPreferenceLearner
from hitl.runs import RunSpec
from hitl.train import Algorithm2
from oracles.style import DESCRIPTOR_CLIP, NAMES, descriptors
from studies.ten_users.config import StudyConfig
from studies.ten_users.train import preference_model


def ink(images, numerals):
    """A toy descriptor: mean ink and its row-centroid, per image."""
    x = np.asarray(images, np.float64).reshape(len(images), 28, 28)
    m = x.mean((1, 2))
    rows = (x.sum(2) * np.arange(28)).sum(1) / np.maximum(x.sum((1, 2)), 1e-9) / 28
    return np.stack([m * 10, rows], 1)


def blobs(rng, n):
    x = np.zeros((n, 1, 28, 28), np.float32)
    for i in range(n):
        h = rng.integers(2, 14)
        top = rng.integers(0, 28 - h)
        x[i, 0, top:top + h, 8:20] = rng.uniform(0.3, 1.0)
    return x


def answered(rng, n, utility):
    left, right = blobs(rng, n), blobs(rng, n)
    d = utility(left) - utility(right)
    mu = (rng.random(n) < 1 / (1 + np.exp(-d))).astype(float)  # Bradley-Terry answers (eq. 1)
    return left, right, mu


def test_fit_is_the_exact_minimiser_of_eq2_plus_l2():
    rng = np.random.default_rng(0)
    util = lambda x: 4 * ink(x, None)[:, 0]
    learner = DescriptorPreferenceLearner([1], [3], ink, ensemble=1, l2=0.05)
    left, right, mu = answered(rng, 60, util)
    mu[:5] = 0.5  # Both
    for a, b, m in zip(left, right, mu):
        learner.add(0, a, b, m)
    learner.fit()
    # stationarity: the gradient of mean eq. 2 + l2 |w|^2 vanishes at the returned w
    w = learner.w[0, 0].clone().requires_grad_(True)
    phi = lambda x: torch.as_tensor(np.concatenate([ink(x, None), ink(x, None) ** 2], 1)) / learner.scale[0]
    dz = (phi(left) - phi(right)) @ w
    y = torch.as_tensor(mu)
    loss = -(y * torch.nn.functional.logsigmoid(dz) + (1 - y) * torch.nn.functional.logsigmoid(-dz)).mean() \
        + 0.05 * (w ** 2).sum()
    loss.backward()
    assert w.grad.abs().max() < 1e-10


def test_a_learnable_taste_is_recovered_from_noisy_answers():
    rng = np.random.default_rng(1)
    util = lambda x: -8 * (ink(x, None)[:, 1] - 0.3) ** 2 * 10  # wants ink high on the board
    learner = DescriptorPreferenceLearner([1, 2], [3, 3], ink, ensemble=3)
    for a, b, m in zip(*answered(rng, 200, util)):
        learner.add(0, a, b, m)
    for a, b, m in zip(*answered(rng, 200, lambda x: -util(x))):  # run 1: the opposite taste
        learner.add(1, a, b, m)
    learner.fit(gen=torch.Generator().manual_seed(0))
    test_l, test_r = blobs(rng, 300), blobs(rng, 300)
    truth = util(test_l) > util(test_r)
    assert learner.accuracy(0, test_l, test_r, truth) > 0.85
    assert learner.accuracy(1, test_l, test_r, ~truth) > 0.85
    s = learner.member_scores(torch.as_tensor(np.stack([test_l[:10], test_l[:10]])))
    assert s.shape == (2, 3, 10)
    assert (s.std(1) > 0).any()  # bootstrap members disagree: active selection has a signal


def test_descriptor_h_rejects_neither_and_round_only_training():
    learner = DescriptorPreferenceLearner([1], [3], ink)
    with pytest.raises(ValueError, match="Neither"):
        learner.add(0, np.zeros((1, 28, 28)), np.zeros((1, 28, 28)), None)
    learner.add(0, np.zeros((1, 28, 28)), np.ones((1, 28, 28)), 1.0)
    with pytest.raises(ValueError, match="h_replay"):
        learner.fit(only=[[0]])
    with pytest.raises(ValueError, match="one numeral per run"):
        DescriptorPreferenceLearner([1, 2], [3], ink)


def test_style_descriptors_are_z_units_and_clip_empty_images():
    from sim.datasets import load_digits

    data = load_digits()
    x = data.of(3)[:200]
    f = descriptors(x, 3)
    assert f.shape == (200, len(NAMES)) and np.isfinite(f).all()
    assert np.abs(np.median(f, 0)).max() < 0.5  # MNIST's own digits sit near z = 0
    empty = descriptors(np.zeros((2, 28, 28)), [3, 5])
    assert (empty == DESCRIPTOR_CLIP).all()


def test_algorithm2_trains_resumes_and_selects_with_a_descriptor_h(tmp_path):
    """The descriptor H drops into Algorithm 2: active selection, the reward, and checkpoints
    (a run stopped at 10 and resumed equals one trained straight through)."""
    from tests_support import InkRater

    cfg = HitlConfig(T=20, H=3, S=2, K=4, N=16, checkpoint_every=5, seed=2)
    specs = [RunSpec("ink/1", 1, user="ink", seed=2), RunSpec("nopref/1", 1, preference=False, seed=2)]
    factory = preference_model("descriptors", cfg.ensemble)
    a = Algorithm2(specs, {"ink": InkRater()}, cfg, preference_model=factory).train()
    assert isinstance(a.pref, DescriptorPreferenceLearner) and a.pref.count(0) > 0
    assert np.isfinite([h["h_accuracy"] for h in a.history if "h_accuracy" in h]).all()
    Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path, preference_model=factory).train(until=10)
    torch.load(tmp_path / "checkpoint.pt", weights_only=True)  # loads without pickled code
    d = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path, preference_model=factory)
    assert d.iteration == 10 and d.pref.count(0) > 0
    d.train()
    assert torch.equal(a.pref.w, d.pref.w) and a.pref.count(0) == d.pref.count(0)
    assert all(torch.equal(v, d.G.state_dict()[k]) for k, v in a.G.state_dict().items())
    assert preference_model("cnn", 3) is None
    with pytest.raises(Exception, match="h_model"):
        StudyConfig(h_model="transformer")


def test_the_same_writing_is_measured_once_for_selection_and_reward():
    calls = []

    def counting(images, numerals):
        calls.append(len(images))
        return ink(images, numerals)

    rng = np.random.default_rng(3)
    learner = DescriptorPreferenceLearner([1], [3], counting, ensemble=2)
    for a, b, m in zip(*answered(rng, 20, lambda x: ink(x, None)[:, 0])):
        learner.add(0, a, b, m)
    learner.fit()
    imgs = torch.as_tensor(blobs(rng, 16))[None]
    calls.clear()
    first = learner.member_scores(imgs)
    again = learner.scores(imgs)
    assert calls == [16] and torch.equal(first.mean(1), again)
    learner.scores(imgs + 0.01)  # other writing is measured anew
    assert calls == [16, 16]

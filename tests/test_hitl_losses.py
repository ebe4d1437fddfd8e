"""Eq. 1, 2, 7, 11, 12, 13 and the stacked networks."""
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from hitl.config import HitlConfig
from hitl.policy import make_policy
from sim.config import ConfigError, from_mapping
from hitl.feedback import Answer
from hitl.losses import (DiscriminatorLoss, GeneratorLoss, PreferenceLoss, alpha_schedule, bradley_terry_prob,
                         knn_entropy_reward,
                         combined_reward, preference_loss)
from hitl.networks import ConvCritic, Generator
from hitl.selection import active_pairs, random_pairs


def test_bradley_terry_probability_by_hand():
    # eq. 1: exp(2) / (exp(2) + exp(0.5))
    p = bradley_terry_prob(torch.tensor(2.0), torch.tensor(0.5))
    assert float(p) == pytest.approx(math.exp(2) / (math.exp(2) + math.exp(0.5)), abs=1e-7)
    assert float(bradley_terry_prob(torch.tensor(1.0), torch.tensor(1.0))) == 0.5


def test_preference_loss_by_hand_including_both():
    h1, h2 = torch.tensor([2.0, 2.0, 2.0]), torch.tensor([0.5, 0.5, 0.5])
    p = math.exp(2) / (math.exp(2) + math.exp(0.5))
    loss = preference_loss(h1, h2, torch.tensor([1.0, 0.0, 0.5]))
    expected = [-math.log(p), -math.log(1 - p), -(0.5 * math.log(p) + 0.5 * math.log(1 - p))]
    np.testing.assert_allclose(loss.numpy(), expected, rtol=1e-6)


def test_answers_map_to_mu_and_neither_never_reaches_the_loss():
    assert [a.mu for a in Answer] == [1.0, 0.0, 0.5, None]
    assert Answer.parse(" Left ") is Answer.LEFT
    with pytest.raises(ValueError, match="left, right, both, neither"):
        Answer.parse("up")
    with pytest.raises(ValueError, match="Neither"):
        preference_loss(torch.zeros(2), torch.zeros(2), torch.tensor([1.0, float("nan")]))


def test_preference_loss_module_masks_padding_and_sums_runs():
    H = ConvCritic([1, 2], "H")
    x = torch.rand(2, 3, 1, 28, 28)
    y = torch.rand(2, 3, 1, 28, 28)
    mu = torch.tensor([[1.0, 0.0, 0.5], [1.0, 1.0, 0.0]])
    w = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    out = PreferenceLoss(H)(TensorDict(left=x, right=y, mu=mu, weight=w))
    h = H(torch.cat([x, y], 1))
    per = preference_loss(h[:, :3], h[:, 3:], mu)
    expected = per[0, :2].mean() + per[1].mean()
    assert float(out["loss_preference"]) == pytest.approx(float(expected), rel=1e-6)


def test_alpha_goes_from_zero_to_one_over_T():
    T = 800
    a = [alpha_schedule(i, T) for i in range(T + 1)]
    assert a[0] == 0.0 and a[-1] == 1.0 and a[400] == 0.5
    assert all(b >= c for b, c in zip(a[1:], a))
    d = [alpha_schedule(i, T, start=500) for i in range(T + 1)]
    assert d[500] == 0.0 and d[650] == pytest.approx(0.5) and d[800] == 1.0 and max(d[:501]) == 0.0
    assert float(combined_reward(torch.tensor(3.0), torch.tensor(1.0), 0.25)) == 1.5  # eq. 12


def test_discriminator_loss_uses_smoothed_labels_in_range():
    D = ConvCritic([0], "D")
    real, fake = torch.rand(1, 8, 1, 28, 28), torch.rand(1, 8, 1, 28, 28)
    gen = torch.Generator().manual_seed(0)
    out = DiscriminatorLoss(D)(TensorDict(real=real, fake=fake), generator=gen)
    # reproduce the smoothed targets: real ~ U[0.7, 1.2], fake ~ U[0, 0.3]
    u = torch.rand(1, 16, generator=torch.Generator().manual_seed(0))
    target = torch.cat([0.7 + 0.5 * u[:, :8], 0.3 * u[:, 8:]], 1)
    logits = D(torch.cat([real, fake], 1))
    ref = torch.nn.functional.binary_cross_entropy_with_logits(logits, target)
    assert float(out["loss_discriminator"]) == pytest.approx(float(ref), rel=1e-6)
    assert 0.7 <= target[:, :8].min() and target[:, :8].max() <= 1.2 and target[:, 8:].max() <= 0.3


def _block_images(values):
    """Images whose 2x2-pooled vectors differ in one coordinate only: the top-left block = v."""
    x = torch.zeros(len(values), 1, 28, 28)
    for n, v in enumerate(values):
        x[n, 0, :2, :2] = v
    return x


def test_knn_entropy_reward_by_hand():
    # pooled vectors (0), (1), (3), (7) on a line: nearest neighbours at 1, 1, 2, 4
    x = _block_images([0.0, 1.0, 3.0, 7.0])[None]
    r1 = knn_entropy_reward(x, k=1, eps=0.0)
    assert torch.allclose(r1, torch.log(torch.tensor([[1.0, 1.0, 2.0, 4.0]])), atol=1e-6)
    # second neighbours: 0 -> 3, 1 -> 2, 3 -> 3 (to 0), 7 -> 6 (to 1)
    r2 = knn_entropy_reward(x, k=2, eps=1e-3)
    assert torch.allclose(r2, torch.log(1e-3 + torch.tensor([[3.0, 2.0, 3.0, 6.0]])), atol=1e-6)
    # duplicates: an image's own zero distance is skipped, its twin's is not
    twin = knn_entropy_reward(_block_images([2.0, 2.0, 5.0])[None], k=1, eps=1e-3)
    assert torch.allclose(twin, torch.log(torch.tensor([[1e-3, 1e-3, 3.001]])), atol=1e-6)


def test_knn_entropy_reward_keeps_runs_apart_and_checks_k():
    a, b = _block_images([0.0, 1.0, 3.0, 7.0]), _block_images([0.0, 10.0, 30.0, 70.0])
    both = knn_entropy_reward(torch.stack([a, b]), k=1)
    assert torch.equal(both[0], knn_entropy_reward(a[None], k=1)[0])
    assert torch.equal(both[1], knn_entropy_reward(b[None], k=1)[0])
    # a collapsed batch (all alike) scores below a spread one, sample for sample
    assert (knn_entropy_reward(_block_images([1.0] * 4)[None]) < knn_entropy_reward(a[None])).all()
    with pytest.raises(ValueError, match="k must satisfy"):
        knn_entropy_reward(a[None], k=4)
    with pytest.raises(ValueError, match="images must be"):
        knn_entropy_reward(a, k=1)


@pytest.mark.parametrize("sigma", [1.0, 0.5])
def test_generator_loss_is_reinforce_with_the_policy_gaussian_log_prob(sigma):
    G = Generator([3])
    policy = make_policy(G, runs=1, sigma=sigma)
    z = torch.randn(1, 5, 10)
    action = G(z).detach() + sigma * torch.randn(1, 5, 6, 3)
    reward = torch.tensor([[1.0, 0.0, 2.0, -1.0, 0.5]])
    loss = GeneratorLoss(policy, baseline="none")(TensorDict(z=z, action=action, reward=reward, batch_size=[1, 5]))
    logp = torch.distributions.Normal(G(z), sigma).log_prob(action).sum((-1, -2))  # eq. 3, Sigma = sigma^2 I
    assert float(loss["loss_generator"]) == pytest.approx(float(-(logp * reward).mean()), rel=1e-6)
    with_base = GeneratorLoss(policy, baseline="mean")(TensorDict(z=z, action=action, reward=reward + 100))
    assert float(with_base["loss_generator"]) == pytest.approx(
        float(-(logp * (reward - reward.mean())).mean()), rel=1e-5)  # a constant shift changes nothing
    # the loss's gradient reaches G through the actor (one policy, one set of weights)
    loss["loss_generator"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in G.parameters())


def test_generator_loss_reads_renamed_keys():
    G = Generator([1])
    loss = GeneratorLoss(make_policy(G, 1, 1.0), baseline="none")
    loss.set_keys(reward="r_total", action="xi")
    z = torch.randn(1, 4, 10)
    td = TensorDict(z=z, xi=G(z).detach(), r_total=torch.ones(1, 4), batch_size=[1, 4])
    assert torch.isfinite(loss(td)["loss_generator"])
    with pytest.raises(KeyError):
        loss(TensorDict(z=z, action=G(z).detach(), reward=torch.ones(1, 4), batch_size=[1, 4]))


def test_the_policy_writes_flat_and_per_run_batches_alike():
    G = Generator([1, 2])
    policy = make_policy(G, runs=2, sigma=1.0)
    z = torch.randn(2, 3, 10)
    flat = policy.get_dist(TensorDict(z=z.reshape(6, 10), batch_size=[6])).mean
    per_run = policy.get_dist(TensorDict(z=z, batch_size=[2, 3])).mean
    torch.testing.assert_close(flat.reshape(2, 3, 6, 3), per_run, rtol=0, atol=0)
    torch.testing.assert_close(per_run, G(z), rtol=0, atol=0)


def test_stacked_runs_equal_single_runs():
    seeds = [5, 6, 7]
    stacked, singles = ConvCritic(seeds, "D"), [ConvCritic([s], "D") for s in seeds]
    x = torch.rand(3, 4, 1, 28, 28)
    out = stacked(x)
    for r, m in enumerate(singles):
        torch.testing.assert_close(out[r], m(x[r:r + 1])[0], rtol=1e-5, atol=1e-6)
    g, gs = Generator(seeds), [Generator([s]) for s in seeds]
    z = torch.randn(3, 4, 10)
    for r, m in enumerate(gs):
        torch.testing.assert_close(g(z)[r], m(z[r:r + 1])[0])
    mean = g(z)
    assert mean[..., :2].min() >= 0 and mean[..., :2].max() <= 28 and mean[..., 2].max() <= 5


def test_pair_selection_without_replacement():
    rng = np.random.default_rng(0)
    p = random_pairs(64, 10, rng)
    assert p.shape == (10, 2) and len(set(p.ravel())) == 20
    h = torch.randn(3, 64)
    a = active_pairs(h, 10, rng)
    assert a.shape == (10, 2) and len(set(a.ravel())) == 20
    # the most disagreed-on pair comes first
    ps = torch.sigmoid(h[:, :, None] - h[:, None, :]).std(0)
    ps.fill_diagonal_(-1)
    i, j = divmod(int(ps.argmax()), 64)
    assert set(a[0]) == {i, j}
    with pytest.raises(ValueError, match="at least 20"):
        random_pairs(10, 10, rng)


def test_config_names_bad_fields_and_values():
    with pytest.raises(ConfigError, match="unknown field.*Tt"):
        from_mapping(HitlConfig, {"Tt": 3})
    with pytest.raises(ConfigError, match="expects int"):
        from_mapping(HitlConfig, {"T": "many"})
    with pytest.raises(ConfigError, match="selection must be"):
        HitlConfig(selection="clever")
    with pytest.raises(ConfigError, match="N >= 2K"):
        HitlConfig(N=8, K=10)
    assert HitlConfig().queries_per_run == 290  # rounds at i = 510, 520, ..., 790: 29 x K=10
    with pytest.raises(ConfigError, match="diversity must be >= 0"):
        HitlConfig(diversity=-0.1)
    with pytest.raises(ConfigError, match="diversity_k"):
        HitlConfig(N=16, K=4, diversity_k=16)
    paper = HitlConfig.paper()
    assert (paper.alpha == "paper" and paper.h_steps == 1 and paper.diversity == 0.0 and not paper.diversity_fade
            and paper.alpha_max == 1.0)


def test_pessimistic_reward_is_the_ensembles_lower_bound():
    from hitl.losses import pessimistic_reward

    m = torch.tensor([[[1.0, 0.0], [3.0, 0.0]]])  # [P=1, E=2, n=2]
    assert torch.equal(pessimistic_reward(m, 0.0), m.mean(1))
    # mean 2 and 0, population std 1 and 0: 2 - 0.5 * 1, 0 - 0
    assert torch.allclose(pessimistic_reward(m, 0.5), torch.tensor([[1.5, 0.0]]))


def test_alpha_max_floors_the_discriminators_weight():
    from hitl.config import HitlConfig
    from hitl.runs import RunSpec
    from hitl.train import Algorithm2
    from tests_support import InkRater

    cfg = HitlConfig(T=20, H=5, S=5, K=2, N=8, alpha_max=0.6)
    algo = Algorithm2([RunSpec("ink/5", 5, user="ink", seed=0)], {"ink": InkRater()}, cfg)
    images = torch.rand(1, 8, 1, 28, 28)
    assert [algo.reward(i, images)[1] for i in (5, 10, 19)] == [0.0, pytest.approx(5 / 15), 0.6]


def test_a_floor_on_the_spread_keeps_a_flat_preference_reward_small():
    """standardize_rewards with std_floor s: rows spread more than s are z-scored as before;
    a flatter row is divided by s (by hand: [0, 2] has std sqrt 2)."""
    from hitl.losses import standardize_rewards

    r = torch.tensor([[0.0, 2.0], [0.0, 0.2], [3.0, 3.0]], dtype=torch.float64)
    z = standardize_rewards(r, std_floor=1.0)
    assert torch.allclose(z[0], torch.tensor([-1.0, 1.0], dtype=torch.float64) / math.sqrt(2))  # std > 1: the z-score
    assert torch.allclose(z[1], torch.tensor([-0.1, 0.1], dtype=torch.float64))  # std 0.141 < 1: divided by 1
    assert torch.equal(z[2], torch.zeros(2, dtype=torch.float64))
    plain = standardize_rewards(r)
    assert torch.allclose(plain[1], torch.tensor([-1.0, 1.0], dtype=torch.float64) / math.sqrt(2), atol=1e-5)
    assert torch.equal(standardize_rewards(r, 0.0), plain)  # 0: the z-score, bit for bit


def test_preference_options_are_checked():
    from hitl.config import HitlConfig
    from sim.config import ConfigError

    for bad, why in [(dict(h_weight_decay=-1.0), "h_weight_decay"), (dict(h_shift=5), "h_shift"),
                     (dict(pessimism=float("nan")), "pessimism"), (dict(alpha_max=0.0), "alpha_max"),
                     (dict(pessimism=1.0, ensemble=1, selection="random"), "ensemble of at least 2"),
                     (dict(h_std_floor=-0.5), "h_std_floor"), (dict(h_std_floor=float("inf")), "h_std_floor")]:
        with pytest.raises(ConfigError, match=why):
            HitlConfig(**bad)


def test_shift_augmentation_moves_each_image_within_its_bound():
    from hitl.preference import PreferenceLearner

    h = PreferenceLearner([0], shift=2)
    x = torch.zeros(3, 50, 1, 28, 28)
    x[..., 14, 14] = 1.0  # one ink pixel in the middle of every image
    y = h._shifted(x, torch.Generator().manual_seed(0))
    assert torch.equal(y.sum((-1, -2, -3)), x.sum((-1, -2, -3)))  # nothing lost inside the margin
    where = y.reshape(150, 28 * 28).argmax(1)
    dy, dx = where // 28 - 14, where % 28 - 14
    assert dy.abs().max() == 2 and dx.abs().max() == 2 and len(set(zip(dy.tolist(), dx.tolist()))) == 25


def test_fit_shifts_each_training_image_once():
    # the images eq. 2 sees in fit are moved by at most h_shift pixels (not twice: up to 2 h_shift)
    from hitl.preference import PreferenceLearner

    h = PreferenceLearner([0, 1], ensemble=3, shift=1)
    img = np.zeros((1, 28, 28), np.float32)
    img[0, 14, 14] = 1.0
    for p in range(2):
        for _ in range(4):
            h.add(p, img, img, 1.0)
    seen = []
    loss = h.loss
    h.loss = lambda td: (seen.append(td["left"].clone()), loss(td))[1]
    h.fit(5, 16, torch.Generator().manual_seed(0))
    left = torch.cat([s.reshape(-1, 28 * 28) for s in seen])  # padding slots repeat pair 0: inked too
    where = left.argmax(1)
    dy, dx = where // 28 - 14, where % 28 - 14
    assert len(left) > 20 and dy.abs().max() == 1 and dx.abs().max() == 1

"""Behaviour cloning before Algorithm 1 (``imitation``, ours): both learners fit demonstrations
by maximum likelihood under their own policies, and the studies' paper mode leaves it off."""
import numpy as np
import pytest
import torch

from hitl.strokes.gan import GanHyper, StrokeGAN, nearest_trajectory
from hitl.strokes.lstm import LstmHyper, StrokeLSTMGAN
from sim.config import ConfigError
from sim.strokes.loop_camera import LoopCamera
from studies.strokes.gan import StrokesGanConfig
from studies.strokes.lstm import StrokesLstmConfig
from studies.strokes.training import make_robot

# one hook-like stroke, five points (x, y, pressure) in paper units, inside the 4..24 frame
STROKE = np.array([[5.0, 8.0, 2.5], [10.0, 8.5, 2.2], [16.0, 9.0, 2.0], [21.0, 10.0, 2.4], [18.0, 15.0, 0.8]],
                  np.float32)


def _lstm(**hp):
    torch.set_num_threads(1)
    robot = make_robot("fast")
    return StrokeLSTMGAN(robot, np.zeros((28, 28), np.float32), 5, LstmHyper(**hp), seed=0), robot


def test_lstm_teacher_forcing_sees_the_demonstration_written_so_far():
    learner, robot = _lstm()
    demos = np.stack([STROKE, STROKE + [1.0, 2.0, 0.0]])
    points, inputs = learner.demonstration_data(demos)
    assert inputs.shape == (2, 5, 1, 28, 28) and not inputs[:, 0].any()  # p_0 blank
    for i in range(1, 5):
        np.testing.assert_array_equal(inputs[:, i].numpy(), LoopCamera()(robot(demos[:, :i]).tip_paths))
    np.testing.assert_array_equal(points.numpy(), demos)


@pytest.mark.slow
def test_lstm_cloned_from_one_stroke_writes_that_stroke():
    learner, _ = _lstm(ema=0.9)
    demos = np.repeat(STROKE[None], 64, 0)
    before = learner.rollout(16, deterministic=True).points
    info = learner.imitate(demos, steps=400, lr=3e-3)
    after = learner.rollout(16, deterministic=True).points
    assert info["steps"] == 400 and info["loss_last"] < info["loss_first"]
    assert np.abs(before - STROKE).max() > 3.0  # the untrained LSTM writes something else
    assert np.abs(after - STROKE).max() < 1.0  # the means: within a paper unit of every point
    for a, b in zip(learner.G_ema.state_dict().values(), learner.G.state_dict().values()):
        torch.testing.assert_close(a, b)  # the moving average starts at the cloned G


def test_gan_cloned_from_one_stroke_takes_its_pixels_and_widths_as_modes():
    torch.set_num_threads(1)
    learner = StrokeGAN(make_robot("fast"), GanHyper(), seed=0)
    demos = np.repeat(STROKE[None], 64, 0)
    learner.imitate(demos, steps=150, lr=3e-3)
    mode = learner.sample(8, temperature=0.0).trajectory
    np.testing.assert_array_equal(mode, np.repeat(nearest_trajectory(STROKE, 20)[None], 8, 0))


@pytest.mark.parametrize("make", [lambda: _lstm()[0], lambda: StrokeGAN(make_robot("fast"), GanHyper(), seed=0)])
def test_demonstrations_of_the_wrong_shape_are_refused_before_any_step(make):
    learner = make()
    w = [p.detach().clone() for p in learner.G.parameters()]
    with pytest.raises(ValueError, match="points"):
        learner.imitate(np.zeros((4, 3, 3), np.float32), steps=5)
    with pytest.raises(ValueError, match=r"\[N, points, 3\]"):
        learner.imitate(np.zeros((4, 5), np.float32), steps=5)
    assert all(torch.equal(a, b) for a, b in zip(w, learner.G.parameters()))


@pytest.mark.parametrize("cls", [StrokesLstmConfig, StrokesGanConfig])
def test_the_papers_algorithm_turns_imitation_off_and_bad_settings_are_named(cls):
    assert cls(imitation=500, paper=True, progress=False).imitation == 0
    with pytest.raises(ConfigError, match="imitation"):
        cls(imitation=-1, progress=False)
    with pytest.raises(ConfigError, match="imitation_lr"):
        cls(imitation=10, imitation_lr=0.0, progress=False)
    with pytest.raises(ConfigError, match="imitation_schedule must be one of constant, cosine; got 'linear'"):
        cls(imitation=10, imitation_schedule="linear", progress=False)
    assert cls(imitation_schedule="cosine", paper=True, progress=False).imitation_schedule == "constant"


def test_cosine_schedule_anneals_from_lr_to_zero():
    from hitl.strokes.adversarial import imitation_lr_factor
    assert [imitation_lr_factor("constant", i, 4) for i in range(4)] == [1.0] * 4
    np.testing.assert_allclose([imitation_lr_factor("cosine", i, 4) for i in range(5)],
                               [1.0, (1 + 0.5 ** 0.5) / 2, 0.5, (1 - 0.5 ** 0.5) / 2, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="schedule"):
        imitation_lr_factor("step", 0, 4)


def test_cosine_cloning_takes_the_learning_rate_its_factor_says():
    """Each cloning step under ``"cosine"`` is the Adam step at lr times the factor: the same
    weights as a hand-written loop setting that learning rate; ``"constant"`` differs from it."""
    torch.set_num_threads(1)
    demos = np.repeat(STROKE[None], 8, 0)

    def cloned(schedule):
        learner = StrokeGAN(make_robot("fast"), GanHyper(), seed=0)
        learner.imitate(demos, steps=6, lr=3e-3, schedule=schedule)
        return [p.detach().clone() for p in learner.G.parameters()]

    by_hand = StrokeGAN(make_robot("fast"), GanHyper(), seed=0)
    by_hand.demos = (len(demos), by_hand.demonstration_data(demos))
    opt = torch.optim.Adam(by_hand.G.parameters(), lr=3e-3, **by_hand.adam_kw)
    for step in range(6):
        opt.param_groups[0]["lr"] = 3e-3 * 0.5 * (1 + np.cos(np.pi * step / 6))
        loss = by_hand.demonstration_loss()
        opt.zero_grad()
        loss.backward()
        opt.step()
    cosine = cloned("cosine")
    assert all(torch.equal(a, b) for a, b in zip(cosine, by_hand.G.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(cosine, cloned("constant")))
    with pytest.raises(ValueError, match="schedule must be one of constant, cosine"):
        StrokeGAN(make_robot("fast"), GanHyper(), seed=0).imitate(demos, steps=2, schedule="warm")


def test_demonstrations_come_from_the_training_split_only():
    from sim.strokes.dataset import resampled_tip_paths
    from studies.strokes.bench import prepare

    bench = prepare(per_type=400, seed=0, judge_seed=202, judge_epochs=8)
    name = "right_falling"
    demos = bench.demonstrations(name, 5)
    train = bench.train.of(name)
    np.testing.assert_array_equal(demos, resampled_tip_paths(train.centrelines, train.pressures, 5))
    for part in (bench.validation.of(name), bench.test.of(name)):
        other = resampled_tip_paths(part.centrelines, part.pressures, 5)
        nearest = np.abs(demos[:, None] - other[None]).max((2, 3)).min(0)  # each strokes's nearest demonstration
        assert (nearest > 0).all()  # no validation or held-out stroke is among them


@pytest.mark.slow
def test_imitation_weight_pulls_every_g_step_towards_the_demonstrations():
    """With D's reward the same for every stroke (zero weights: the normalised advantage is 0),
    REINFORCE moves nothing and the g-steps are the demonstrations' likelihood alone."""
    learner, _ = _lstm(imitation_weight=1.0, lr_g=3e-3)
    with pytest.raises(RuntimeError, match="imitate"):
        learner.g_step()  # no demonstrations yet
    for p in learner.D.parameters():
        torch.nn.init.zeros_(p)
    learner.imitate(np.repeat(STROKE[None], 64, 0), steps=0)
    for _ in range(300):
        learner.g_step()
    assert np.abs(learner.rollout(16, deterministic=True).points - STROKE).max() < 1.0
    plain, _ = _lstm(lr_g=3e-3)  # the same steps without the term leave G where it was
    for p in plain.D.parameters():
        torch.nn.init.zeros_(p)
    before = plain.rollout(16, deterministic=True, gen=torch.Generator().manual_seed(1)).points
    for _ in range(20):
        plain.g_step()
    np.testing.assert_allclose(plain.rollout(16, deterministic=True, gen=torch.Generator().manual_seed(1)).points,
                               before, atol=1e-4)


def _two_strokes():
    other = STROKE.copy()
    other[:, 1] = 28 - other[:, 1]  # the same stroke mirrored top to bottom
    return other, np.concatenate([np.repeat(STROKE[None], 32, 0), np.repeat(other[None], 32, 0)])


@pytest.mark.slow
def test_best_of_many_lets_the_lstms_noise_choose_between_two_demonstrated_strokes():
    """Plain maximum likelihood of two strokes writes their average (the noise c_0 is ignored);
    with the best of 8 noise draws c_0 chooses one of them, and both get written."""
    other, demos = _two_strokes()
    share = {}
    for m in (1, 8):
        learner, _ = _lstm(imitation_samples=m)
        learner.imitate(demos, steps=400, lr=3e-3)
        p = learner.rollout(200, deterministic=True, gen=torch.Generator().manual_seed(5)).points
        share[m] = [(np.abs(p - s).max((1, 2)) < 1.0).mean() for s in (STROKE, other)]
    assert max(share[1]) == 0.0  # every stroke an average, neither demonstration
    assert min(share[8]) > 0.25 and sum(share[8]) > 0.7


@pytest.mark.slow
def test_best_of_many_gives_the_gan_whole_strokes_not_mixtures_of_points():
    other, demos = _two_strokes()
    torch.set_num_threads(1)
    learner = StrokeGAN(make_robot("fast"), GanHyper(imitation_samples=8), seed=0)
    learner.imitate(demos, steps=120, lr=3e-3)
    s = learner.sample(200, temperature=0.0, gen=torch.Generator().manual_seed(5)).trajectory
    share = [(s == nearest_trajectory(t, 20)).all((1, 2)).mean() for t in (STROKE, other)]
    # G's points are independent given z: z picks the stroke (both written, ideally half each; the
    # split's exact share is training's and moves with the CPU, so only "both, clearly" is asserted)
    assert min(share) > 0.25 and sum(share) > 0.9


@pytest.mark.parametrize("make", [lambda: _lstm(imitation_samples=6)[0],
                                  lambda: StrokeGAN(make_robot("fast"), GanHyper(imitation_samples=6), seed=0)])
def test_best_of_many_taken_again_on_the_best_draw_equals_the_full_graph(make, monkeypatch):
    """Picking the best draw without a graph and taking its likelihood again gives the loss and
    the gradient of the max over every draw's graph (the max's gradient is the best draw's)."""
    demos = np.stack([STROKE, STROKE + [1.0, 2.0, 0.0], STROKE - [2.0, 1.0, 0.0]])
    results = []
    for reselect in (True, False):
        learner = make()
        monkeypatch.setattr(type(learner), "reselectable", property(lambda self, reselect=reselect: reselect))
        monkeypatch.setattr(type(learner), "select_in_bfloat16", False)
        data = learner.demonstration_data(demos)
        learner.G.zero_grad()
        loss = learner.imitation_loss(data, torch.tensor([0, 1, 2, 1]))
        loss.backward()
        results.append((loss.detach(), [p.grad.clone() for p in learner.G.parameters()]))
    (l_fast, g_fast), (l_full, g_full) = results
    torch.testing.assert_close(l_fast, l_full, rtol=1e-5, atol=1e-5)
    assert any(g.abs().sum() > 0 for g in g_fast)
    for a, b in zip(g_fast, g_full):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_the_lstm_with_step_noise_keeps_every_draws_graph():
    assert _lstm()[0].reselectable and not _lstm(step_noise=2)[0].reselectable


def test_the_gans_bfloat16_search_picks_the_float32_best_draws():
    """Where the CPU does bfloat16, the GAN searches its draws in it: on a cloned G (near ties
    matter most once the draws' likelihoods are close) it picks the draws float32 picks."""
    if not StrokeGAN.select_in_bfloat16:
        pytest.skip("no native bfloat16 on this CPU: the search runs in float32")
    torch.set_num_threads(1)
    learner = StrokeGAN(make_robot("fast"), GanHyper(imitation_samples=16), seed=0)
    rng = np.random.default_rng(0)
    demos = STROKE[None] + rng.normal(0, [1.5, 1.5, 0.3], (64, 5, 3)).astype(np.float32)
    learner.imitate(demos, steps=60, lr=3e-3)
    data = learner.demonstration_data(demos)
    noise = learner.noise(16 * 64)
    picks = []
    for bf in (False, True):
        with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf):
            picks.append(learner.demonstration_log_prob(data, torch.arange(64).repeat(16), noise)
                         .float().view(16, 64).argmax(0))
    assert (picks[0] == picks[1]).float().mean() >= 0.95


def _pooled_gan(**hp):
    torch.set_num_threads(1)
    learner = StrokeGAN(make_robot("fast"), GanHyper(**hp), seed=0)
    rng = np.random.default_rng(1)
    demos = STROKE[None] + rng.normal(0, [1.5, 1.5, 0.3], (12, 5, 3)).astype(np.float32)
    learner.imitate(demos, steps=0)
    return learner, learner.demonstration_data(demos)


def test_the_gans_pooled_table_is_each_pairs_likelihood():
    learner, data = _pooled_gan()
    pool, idx = learner.noise(7), torch.tensor([3, 0, 11, 3, 5])
    table = learner.demonstration_log_prob_table(data, idx, pool)
    pairs = learner.demonstration_log_prob(data, idx.repeat(7), pool.repeat_interleave(5, 0)).view(7, 5)
    assert table.shape == (7, 5)
    torch.testing.assert_close(table, pairs.detach(), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("reverse", [0.0, 0.5])
def test_the_pooled_loss_is_each_demonstrations_best_draw_and_each_draws_best_demonstration(reverse, monkeypatch):
    """Forward: each demonstration of the batch under the pool's draw that explains it best;
    with ``imitation_reverse``: plus, weighted, each of the first ``batch`` draws' likelihood of
    the demonstration (of all of them) it explains best.  Checked against a brute-force search."""
    monkeypatch.setattr(StrokeGAN, "select_in_bfloat16", False)
    learner, data = _pooled_gan(imitation_pool=9, imitation_reverse=reverse)
    idx = torch.tensor([2, 7, 7, 10])
    state = learner.gen.get_state()
    loss = learner.imitation_loss(data, idx)
    learner.gen.set_state(state)
    pool = learner.noise(9)  # the draws the loss took
    with torch.no_grad():
        ll = torch.stack([learner.demonstration_log_prob(data, torch.arange(12), z.expand(12, -1))
                          for z in pool])  # [9, 12]
    expected = -ll[:, idx].amax(0).mean() - reverse * ll[:4].amax(1).mean()
    torch.testing.assert_close(loss.detach(), expected, rtol=1e-5, atol=1e-4)


def test_the_pooled_search_covers_the_demonstrations_better_than_as_many_fresh_draws_each():
    """With a pool of batch x 4 draws each demonstration picks among all of them, against 4 of its
    own (the same G forward per step): after the same cloning, each demonstration is explained
    better by the best of one common set of 256 noise draws (the recall both objectives aim at)."""
    demos = STROKE[None] + np.random.default_rng(1).normal(0, [1.5, 1.5, 0.3], (12, 5, 3)).astype(np.float32)
    common = torch.rand(256, GanHyper().Z, generator=torch.Generator().manual_seed(3)) * 2 - 1
    recall = {}
    for key, hp in (("fresh", {"imitation_samples": 4}), ("pool", {"imitation_pool": 4 * 12})):
        learner, data = _pooled_gan(**hp)
        learner.imitate(demos, steps=80, lr=3e-3)
        with torch.no_grad():
            recall[key] = float(learner.demonstration_log_prob_table(data, torch.arange(12), common).amax(0).mean())
    assert recall["pool"] > recall["fresh"] + 1.0  # nats per stroke (measured: -3.3 against -6.6)


def test_pool_settings_are_checked_before_any_work():
    with pytest.raises(ValueError, match="imitation_pool"):
        GanHyper(imitation_reverse=1.0)  # the reverse direction needs a pool
    with pytest.raises(ValueError, match="imitation_pool"):
        GanHyper(imitation_pool=-1)
    with pytest.raises(ConfigError, match="imitation_pool is the GAN's"):
        StrokesLstmConfig(imitation_pool=64, progress=False)  # the LSTM's likelihood has no table
    assert StrokesGanConfig(imitation_pool=64, imitation_reverse=0.5, progress=False).hyper().imitation_pool == 64


def test_the_gans_bfloat16_pooled_search_picks_the_float32_best_draws():
    if not StrokeGAN.select_in_bfloat16:
        pytest.skip("no native bfloat16 on this CPU: the search runs in float32")
    learner, data = _pooled_gan(imitation_pool=256)
    demos = STROKE[None] + np.random.default_rng(1).normal(0, [1.5, 1.5, 0.3], (12, 5, 3)).astype(np.float32)
    learner.imitate(demos, steps=60, lr=3e-3)
    pool = learner.noise(256)
    picks = []
    for bf in (False, True):
        with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf):
            picks.append(learner.demonstration_log_prob_table(data, torch.arange(12), pool).float().argmax(0))
    assert (picks[0] == picks[1]).float().mean() >= 0.9

"""Issue 20's measures and levers: variety, thickness, writing direction, model selection on the
validation split, minibatch discrimination, the entropy and start rewards, G's moving average."""
import dataclasses

import numpy as np
import pytest
import torch

from hitl.strokes.adversarial import MinibatchDiscrimination, Written, start_reward
from hitl.strokes.gan import GanHyper, StrokeGAN
from sim.fast_writer import FastWriter
from sim.strokes.dataset import StrokeSet
from studies.metrics import variety
from studies.strokes import gan as gan_study
from studies.strokes import lstm as lstm_study
from studies.strokes.bench import prepare, real_tip_paths
from studies.strokes.measures import (direction_agreement, direction_fraction, distinct, thickness_profiles,
                                      thickness_variation)
from studies.strokes.training import Selection


@pytest.fixture(scope="module")
def bench():
    torch.set_num_threads(1)
    return prepare(per_type=400, seed=0, judge_seed=202, judge_epochs=8)


def _points(strokes: StrokeSet, n: int = 32) -> np.ndarray:
    """``n`` waypoints along each real centreline, in writing order, pen down."""
    idx = np.linspace(0, strokes.centrelines.shape[1] - 1, n).round().astype(int)
    way = strokes.centrelines[:, idx]
    return np.concatenate([way, np.full(way.shape[:2] + (1,), 2.0, np.float32)], -1)


def _collapsed_gan(seed: int = 0) -> StrokeGAN:
    """A generator that ignores its noise: every softmax puts almost all its mass on one
    position (five points along a horizontal) and one width."""
    gan = StrokeGAN(FastWriter(n_points=5).write, seed=seed)
    with torch.no_grad():
        gan.G.out.weight.zero_()
        gan.G.out.bias.zero_()
        gan.G.out.bias[torch.arange(5) * 784 + 14 * 28 + torch.arange(4, 25, 5)] = 40.0
        gan.G.out.bias[784 * 5 + torch.arange(5) * 20 + 9] = 40.0
    return gan


# ------------------------------------------------------------------ direction


def test_direction_agreement_of_kanjivg_strokes_is_one_and_of_reversed_strokes_zero(bench):
    """Every type's held-out strokes, measured against the training strokes."""
    for name in bench.data.names:
        held = bench.test.of(name)
        for n in (32, 5):  # the whole centreline, and five waypoints along it
            pts = _points(held, n)
            assert direction_fraction(pts, bench.human_paths[name]) == 1.0, (name, n)
            assert direction_fraction(pts[:, ::-1], bench.human_paths[name]) == 0.0, (name, n)


def test_strokes_without_a_direction_are_left_out():
    template = np.stack([np.linspace(4, 24, 16), np.full(16, 14.0)], 1)[None]  # one human stroke
    pts = np.array([[[5, 5, 0], [9, 9, 2], [9, 9, 0]],  # one pen-down point
                    [[5, 5, 1], [5, 5, 1], [5, 5, 1]],  # all in one place
                    [[20, 9, 1], [5, 9, 1], [5, 9, 0]]], np.float32)  # right to left
    agree, valid = direction_agreement(pts, template)
    assert valid.tolist() == [False, False, True] and not agree[2]
    assert np.isnan(direction_fraction(pts[:2], template))


def test_the_start_reward_pays_for_starting_where_people_do(bench):
    for name in bench.data.names:
        pts = _points(bench.test.of(name), 5)
        assert start_reward(pts, bench.human_starts[name]).mean() > 0.97, name
        assert start_reward(pts[:, ::-1], bench.human_starts[name]).mean() < 0.03, name


# ------------------------------------------------------------------ variety


def test_variety_of_real_strokes_is_near_one_and_of_a_collapsed_generator_near_zero(bench):
    for name in ("horizontal", "right_falling", "vertical_turn_right_hook"):
        held = bench.test.of(name).images
        real = bench.train.of(name).images[:len(held)]
        v = variety(bench.features(real), bench.features(held))
        assert 0.85 < v < 1.15, (name, v)
    held = bench.test.of("horizontal").images
    written = _collapsed_gan().generate(len(held), gen=torch.Generator().manual_seed(0))
    assert variety(bench.features(written.images), bench.features(held)) < 0.01
    assert distinct(written.images) == 1 and distinct(held) == 64
    # the same measure through the bench, as the studies report it
    assert bench.measure("horizontal", written)["variety"] < 0.01


def test_variety_compares_equal_counts():
    with pytest.raises(ValueError, match="equal counts"):
        variety(np.zeros((5, 3)), np.zeros((6, 3)))


# ------------------------------------------------------------------ thickness


def test_thickness_of_real_strokes_varies_like_the_real_ones_and_a_flat_stroke_does_not(bench):
    held = bench.test.of("right_falling")
    prof, valid = thickness_profiles(real_tip_paths(held))
    assert valid.all()
    same = thickness_variation(prof, prof)
    assert same["ratio"] == pytest.approx(1.0) and same["profile_r"] == pytest.approx(1.0)
    assert prof.mean(0).argmax() >= 6  # the right-falling stroke swells into its foot
    flat = real_tip_paths(held).copy()
    flat[..., 2] = 2.0
    fp, _ = thickness_profiles(flat)
    t = thickness_variation(fp, prof)
    assert t["cv"] == pytest.approx(0.0, abs=1e-9) and t["ratio"] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(t["profile_r"])  # a flat profile has no shape to correlate
    lifted = np.array([[[4, 4, -1.0], [20, 4, -1.0]]], np.float32)
    assert not thickness_profiles(lifted)[1].any()  # never on the board: no profile


# ------------------------------------------------------------------ model selection


def test_selection_keeps_the_lowest_validation_fid_of_the_varied_or_the_last_generator():
    offers = [(0, "G", 9.0, 2.0), (0, "EMA", 9.0, 2.0), (5, "G", 4.0, 0.9), (5, "EMA", 3.0, 0.8),
              (10, "G", 2.0, 0.3), (10, "EMA", 6.0, 0.9)]
    varied, fid_only = Selection("validation", 10, True, 0.7), Selection("validation", 10, True, 0.0)
    final = Selection("final", 10, True, 0.7)
    for it, label, f, v in offers:
        for s in (varied, fid_only, final):
            s.offer(it, label, f, v, payload=(it, label))
    assert varied.chosen == {"iteration": 5, "generator": "EMA", "temperature": 1.0, "val_fid": 3.0,
                             "val_variety": 0.8}
    assert varied.kept == (5, "EMA")  # (10, G) has a lower FID but writes near copies
    assert fid_only.chosen["iteration"] == 10 and fid_only.kept == (10, "G")
    assert final.kept == (10, "EMA")
    none_varied = Selection("validation", 10, False, 0.7)
    for it, f in ((0, 9.0), (5, 4.0), (10, 4.0)):
        none_varied.offer(it, "G", f, 0.1, payload=it)
    assert none_varied.kept == 5  # no candidate is varied enough: the lowest FID of all, the first of a tie


def test_selection_snapshots_only_a_candidate_that_becomes_the_best():
    taken = []
    s = Selection("validation", 10, False, 0.7)
    for it, f, v in ((0, 9.0, 1.0), (5, 4.0, 0.2), (10, 6.0, 0.9), (15, 7.0, 0.9)):
        s.offer(it, "G", f, v, payload=it, snapshot=lambda it=it: taken.append(it) or f"weights {it}")
    # 0: best of both slots (one snapshot); 5: best of "any" only (not varied); 10: best varied; 15: neither
    assert taken == [0, 5, 10]
    assert s.kept == 10 and s.kept_snapshot == "weights 10"
    final = Selection("final", 10, False, 0.7)
    final.offer(5, "G", 1.0, 1.0, payload=5, snapshot=lambda: "early")
    final.offer(10, "G", 9.0, 1.0, payload=10, snapshot=lambda: "last")
    assert final.kept_snapshot == "last"


def make_selection_pick(monkeypatch, key: tuple) -> None:
    """Model selection keeps the candidate ``(iteration, generator, temperature)``, whatever its
    validation FID (it is given the lowest), so a test builds the case it needs instead of
    hoping that training, whose scores move with the CPU's arithmetic, lands on it."""
    from studies.strokes.training import Selection

    offer = Selection.offer

    def picked(self, iteration, generator, val_fid, val_variety, payload=None, temperature=1.0, snapshot=None):
        if (iteration, generator, temperature) == key:
            val_fid, val_variety = -1.0, max(val_variety, self.min_variety)
        return offer(self, iteration, generator, val_fid, val_variety, payload, temperature, snapshot)

    monkeypatch.setattr(Selection, "offer", picked)


def test_the_kept_generator_writes_its_own_strokes_again_after_training(bench, monkeypatch):
    """The kept generator's weights are snapshotted when selection takes it: its first set of
    strokes after training is the kept candidate's own (the same FID, exactly), the others are
    new sets of the same generator (FIDs that differ, around it)."""
    make_selection_pick(monkeypatch, (10, "EMA", 1.0))  # kept before the end: its weights come from the snapshot
    cfg = gan_study.StrokesGanConfig(types="horizontal", epochs=30, checkpoints=3, n_eval=40, ema=0.9,
                                     temperatures="1,0.25", kept_draws=4, progress=False, imitation=30,
                                     imitation_pool=256)
    r = gan_study.train_type(cfg, bench, "horizontal", FastWriter(n_points=cfg.T_N).write)
    kept = next(x for x in r["checkpoints"] if (x["iteration"], x["generator"], x["temperature"]) ==
                (r["chosen"]["iteration"], r["chosen"]["generator"], r["chosen"]["temperature"]))
    assert (r["chosen"]["iteration"], r["chosen"]["generator"]) == (10, "EMA")
    assert len(r["kept_fids"]) == 4 and r["kept_fids"][0] == kept["fid"]
    assert len(set(r["kept_fids"])) == 4


@pytest.mark.slow
def test_held_out_scores_only_where_read_change_no_number(bench, monkeypatch):
    """``evaluate_all`` false (the default) writes held-out strokes at temperature 1, at the start
    and at the stages only; a candidate elsewhere is scored on validation alone (NaN held-out).
    Here the kept one is such a candidate (G at epoch 20, not a stage, at temperature 0.25: made
    the selection's pick by giving it the lowest validation FID, whatever training gives): its
    held-out scores come from the same strokes written again after training, so every number,
    the summary's included, equals those of a run that scores every candidate."""
    make_selection_pick(monkeypatch, (20, "G", 0.25))
    kw = dict(types="horizontal", epochs=30, checkpoints=6, n_eval=40, temperatures="1,0.25", kept_draws=2,
              progress=False, imitation=30, imitation_pool=256, seed=2)
    cfgs = [gan_study.StrokesGanConfig(evaluate_all=every, **kw) for every in (True, False)]
    full, lean = (gan_study.train_type(c, bench, "horizontal", FastWriter(n_points=c.T_N).write) for c in cfgs)
    chosen = (lean["chosen"]["iteration"], lean["chosen"]["generator"], lean["chosen"]["temperature"])
    assert chosen == (20, "G", 0.25) and lean["chosen"] == full["chosen"]
    assert lean["kept_fids"] == full["kept_fids"]
    np.testing.assert_array_equal(lean["kept"].images, full["kept"].images)
    assert len(full["checkpoints"]) == len(lean["checkpoints"]) == 7 * 2 * 2  # G and its average
    blanks = 0
    for a, b in zip(full["checkpoints"], lean["checkpoints"]):
        key = (b["iteration"], b["generator"], b["temperature"])
        if b["temperature"] != 1.0 and b["iteration"] not in (0, 5, 15, 30) and key != chosen:  # not a stage
            blanks += 1
            assert all(np.isnan(b[k]) and not np.isnan(a[k]) for k in ("fid", "accuracy", "empty"))
            assert {k: v for k, v in a.items() if k not in ("fid", "accuracy", "empty")} == \
                   {k: v for k, v in b.items() if k not in ("fid", "accuracy", "empty")}
        else:
            assert a == b
    assert blanks == 5  # epochs 10, 20 (the average) and 25 at temperature 0.25
    drop = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert drop(gan_study.summarise(cfgs[0], bench, [full])) == drop(gan_study.summarise(cfgs[1], bench, [lean]))


@pytest.mark.slow
@pytest.mark.parametrize("reference", ["validation", "train+validation"])
def test_model_selection_never_reads_the_held_out_split(bench, reference):
    """Train twice, the second time with every held-out image replaced by noise: the same
    generator is kept (its epoch, kind and strokes), though every held-out score changed; with
    either selection reference (the validation split, or the training and validation strokes)."""
    more = {"select_reference": reference, "val_strokes": 60} if reference != "validation" else {}
    cfg = gan_study.StrokesGanConfig(types="horizontal", epochs=40, checkpoints=4, n_eval=40, ema=0.9,
                                     select="validation", progress=False,
                                     imitation=50, **more)  # cloning reads train only
    write = FastWriter(n_points=cfg.T_N).write
    a = gan_study.train_type(cfg, bench, "horizontal", write)
    t = bench.test
    noise = np.random.default_rng(0).random(t.images.shape).astype(np.float32)
    poisoned = dataclasses.replace(bench, test=dataclasses.replace(t, images=noise), _cache={})
    b = gan_study.train_type(cfg, poisoned, "horizontal", write)
    assert a["chosen"] == b["chosen"]
    np.testing.assert_array_equal(a["kept"].points, b["kept"].points)
    assert [(r["val_fid"], r["val_variety"]) for r in a["checkpoints"]] == \
        [(r["val_fid"], r["val_variety"]) for r in b["checkpoints"]]
    assert all(x["fid"] != y["fid"] for x, y in zip(a["checkpoints"], b["checkpoints"]))
    varied = [r["val_fid"] for r in a["checkpoints"] if r["val_variety"] >= cfg.select_variety]
    assert a["chosen"]["val_fid"] == min(varied or [r["val_fid"] for r in a["checkpoints"]])
    assert {r["generator"] for r in a["checkpoints"]} == {"G", "EMA"}


# ------------------------------------------------------------------ the levers


def test_minibatch_discrimination_sees_copies_in_the_batch():
    layer = MinibatchDiscrimination(8, kernels=3, dims=4)
    copies = torch.ones(6, 8)
    apart = torch.arange(6.0)[:, None] * 100 * torch.ones(6, 8)
    o_copies, o_apart = layer(copies)[:, 8:], layer(apart)[:, 8:]
    torch.testing.assert_close(o_copies, torch.full((6, 3), 5.0))  # 5 identical neighbours each
    assert o_apart.max() < 1e-3
    torch.testing.assert_close(layer(copies)[:, :8], copies)  # the features pass through
    d = StrokeGAN(FastWriter(n_points=5).write, GanHyper(minibatch_kernels=3), seed=0).D
    assert d(torch.zeros(4, 1, 28, 28)).shape == (4,) and d.fc2.in_features == 128 + 3


def test_the_entropy_reward_favours_the_stroke_unlike_the_others():
    gan = StrokeGAN(FastWriter(n_points=5).write, GanHyper(diversity=1.0), seed=0)
    with torch.no_grad():
        for p in gan.D.parameters():
            p.zero_()  # D gives every stroke the same reward: only the entropy reward is left
    images = np.zeros((8, 1, 28, 28), np.float32)
    images[:, 0, 14, 4:24] = 1.0  # seven copies of one horizontal bar ...
    images[3, 0] = 0.0
    images[3, 0, 4:24, 14] = 1.0  # ... and one vertical bar
    total, r_d = gan.rewards(Written(np.zeros((8, 5, 3), np.float32), images, np.zeros((8, 5, 3), np.float32)))
    assert int(total.argmax()) == 3 and float(r_d.std()) == 0.0


def test_the_moving_average_of_g_follows_eq_lerp():
    gan = StrokeGAN(FastWriter(n_points=5).write, GanHyper(ema=0.75), seed=0)
    before = [p.detach().clone() for p in gan.G.parameters()]
    gan.g_step()
    for avg, old, new in zip(gan.G_ema.parameters(), before, gan.G.parameters()):
        torch.testing.assert_close(avg, 0.75 * old + 0.25 * new.detach())
    assert set(gan.generators()) == {"G", "EMA"}
    assert set(StrokeGAN(FastWriter(n_points=5).write, seed=0).generators()) == {"G"}


def test_the_papers_are_one_option_away():
    for cls, extra in ((gan_study.StrokesGanConfig, {"entropy_bonus": 0.3}),
                       (lstm_study.StrokesLstmConfig, {"step_noise": 8})):
        cfg = cls(paper=True, minibatch_kernels=8, diversity=1.0, direction=1.0, ema=0.9, select="validation",
                  **extra)
        assert (cfg.minibatch_kernels, cfg.diversity, cfg.direction, cfg.ema) == (0, 0.0, 0.0, 0.0)
        assert cfg.select == "final" and cfg.baseline == "none"
        assert all(getattr(cfg, k) == 0 for k in extra)
    with pytest.raises(gan_study.ConfigError, match="ema"):
        gan_study.StrokesGanConfig(ema=1.5)


# ------------------------------------------------------------------ sampling temperature


def test_gan_temperature_one_is_the_softmax_and_zero_its_mode():
    gan = StrokeGAN(FastWriter(n_points=5).write, seed=0)
    z = gan.noise(64, torch.Generator().manual_seed(1))
    base = gan.sample(64, z=z, gen=torch.Generator().manual_seed(2))
    one = gan.sample(64, z=z, gen=torch.Generator().manual_seed(2), temperature=1.0)
    np.testing.assert_array_equal(base.trajectory, one.trajectory)  # 1: the paper's sampling, bit for bit
    pos_logits, wid_logits = gan.G(z)
    mode = gan.sample(64, z=z, gen=torch.Generator().manual_seed(2), temperature=0.0)
    assert torch.equal(mode.positions, pos_logits.argmax(-1)) and torch.equal(mode.widths, wid_logits.argmax(-1))


def test_a_lower_gan_temperature_concentrates_the_draws():
    """Drawn 4,000 times from one softmax: at temperature 0.5 the mode's share is that of
    softmax(2 logits), more than at 1."""
    from hitl.strokes.gan import sample_categorical
    logits = torch.tensor([[0.0, 1.0, 2.0]]).expand(4000, 3)
    for t in (1.0, 0.5):
        draws = sample_categorical(logits, torch.Generator().manual_seed(0), temperature=t)
        share = float((draws == 2).float().mean())
        assert share == pytest.approx(float(torch.softmax(logits[0] / t, -1)[2]), abs=0.02)


def test_lstm_temperature_scales_its_noise_and_zero_writes_the_means(bench):
    from hitl.strokes.lstm import StrokeLSTMGAN
    from studies.strokes.training import PrefixWriter
    lstm = StrokeLSTMGAN(PrefixWriter("fast"), bench.mean_image("horizontal"), 2, seed=0)
    noise = lstm.noise(16, torch.Generator().manual_seed(3))
    roll = lambda **kw: lstm.rollout(16, noise=noise, gen=torch.Generator().manual_seed(4), **kw).points  # noqa: E731
    np.testing.assert_array_equal(roll(), roll(temperature=1.0))
    np.testing.assert_array_equal(roll(temperature=0.0), roll(deterministic=True))
    spread = lambda pts: float(np.abs(pts - roll(temperature=0.0)).mean())  # noqa: E731
    assert spread(roll(temperature=0.5)) == pytest.approx(0.5 * spread(roll()), rel=0.05)


def test_selection_may_keep_a_lower_temperature_and_the_papers_choice_never_does():
    varied, final = Selection("validation", 10, False, 0.7), Selection("final", 10, False, 0.7)
    for it, t, f, v in ((10, 1.0, 5.0, 0.9), (10, 0.5, 3.0, 0.8), (10, 0.25, 2.0, 0.5)):
        for s in (varied, final):
            s.offer(it, "G", f, v, payload=t, temperature=t)
    assert varied.chosen["temperature"] == 0.5 and varied.kept == 0.5  # 0.25 writes near copies
    assert final.kept == 1.0


def test_temperatures_must_include_one_and_be_numbers():
    from studies.strokes.config import ConfigError, parse_temperatures
    assert parse_temperatures("1, 0.7,0.5") == (1.0, 0.7, 0.5)
    for bad in ("0.5", "1,-0.5", "1,x", "1,1", "", "1,inf"):
        with pytest.raises(ConfigError, match="temperatures"):
            parse_temperatures(bad)
    with pytest.raises(ConfigError, match="temperatures"):
        gan_study.StrokesGanConfig(temperatures="0.5")
    assert gan_study.StrokesGanConfig(paper=True, temperatures="1,0.5").temperature_list == (1.0,)


def test_the_study_scores_every_temperature_and_keeps_one_of_them(bench):
    cfg = gan_study.StrokesGanConfig(types="horizontal", epochs=20, checkpoints=2, n_eval=40, ema=0.9,
                                     temperatures="1,0.5", progress=False, imitation=20)
    r = gan_study.train_type(cfg, bench, "horizontal", FastWriter(n_points=cfg.T_N).write)
    assert {(x["generator"], x["temperature"]) for x in r["checkpoints"]} == \
        {("G", 1.0), ("G", 0.5), ("EMA", 1.0), ("EMA", 0.5)}
    c = r["chosen"]
    row = next(x for x in r["checkpoints"] if (x["iteration"], x["generator"], x["temperature"]) ==
               (c["iteration"], c["generator"], c["temperature"]))
    assert row["val_fid"] == c["val_fid"] == min(x["val_fid"] for x in r["checkpoints"]
                                                  if x["val_variety"] >= cfg.select_variety) \
        if any(x["val_variety"] >= cfg.select_variety for x in r["checkpoints"]) else True
    assert bench.evaluate("horizontal", r["kept"].images, seed=r["reference"])["fid"] == row["fid"]


# ------------------------------------------------------------------ what the learners' actions allow


def test_the_rewritten_fid_nears_the_real_floor_with_many_points_and_not_with_two(bench):
    """Real strokes rewritten at 32 points score near real against real; a curved stroke cut to
    two points (a straight segment) scores far above it; G's nearest trajectory lies on pixel
    centres and width levels."""
    from hitl.strokes.gan import nearest_trajectory
    n = 100
    floor = bench.real_floor("right_falling", n)
    assert bench.rewritten_fid("right_falling", n, 32) < 2.0 * floor + 1.0
    assert bench.rewritten_fid("right_falling", n, 2) > 5 * floor  # 13x measured (this bench: 158 against 12.2)
    t = nearest_trajectory(np.array([[[3.2, 27.9, 0.26], [-4.0, 30.0, 9.0], [14.5, 0.01, 0.0]]], np.float32), 20)
    np.testing.assert_allclose(t, [[[3.5, 27.5, 0.25], [0.5, 27.5, 5.0], [14.5, 0.5, 0.25]]])
    np.testing.assert_array_equal(nearest_trajectory(t, 20), t)


def test_the_real_floor_is_the_mean_over_fixed_sets_of_training_strokes(bench):
    """One set of n real strokes against the held-out ones is a noisy floor (its FID spreads by a
    factor of several over sets); the floor is the mean over ``FLOOR_DRAWS`` fixed sets, every
    one n distinct training strokes, the same on every call."""
    from studies.metrics import fid
    from studies.strokes.bench import FLOOR_DRAWS
    name, n = "right_falling", 100
    sets = bench.training_subsets(name, n)
    assert len(sets) == FLOOR_DRAWS and len({s.tobytes() for s in sets}) == FLOOR_DRAWS
    assert all(len(np.unique(s)) == n and s.max() < len(bench.train.of(name)) for s in sets)
    assert all(np.array_equal(a, b) for a, b in zip(sets, bench.training_subsets(name, n)))
    train = bench.features(bench.train.of(name).images)
    held = bench.features(bench.held_out(name, n, 0).images)
    each = [fid(train[s], held) for s in sets]
    assert bench.real_floor(name, n) == pytest.approx(np.mean(each), rel=1e-6)
    assert max(each) > 1.2 * min(each)  # why one set is not enough
    with pytest.raises(ValueError, match="training real strokes"):
        bench.training_subsets(name, len(bench.train.of(name)) + 1)


def test_validation_scores_are_the_mean_over_val_draws_sets_and_one_set_is_the_old_one(bench):
    """``val_draws`` sets of validation strokes per candidate, each from its own fixed stream
    (the first the one-set stream, so ``val_draws = 1`` scores as before): selection reads their
    mean FID and variety, and never the held-out strokes."""
    from hitl.strokes.gan import GanHyper, StrokeGAN
    from sim.seeding import torch_generator
    from studies.strokes.gan import StrokesGanConfig
    from studies.strokes.training import make_robot, validation_scores
    learner = StrokeGAN(make_robot("fast"), GanHyper(), seed=0)
    name, n = "right_falling", bench.n_validation("right_falling")
    sets = [bench.validate(name, learner.generate(n, gen=torch_generator(0, name, "validation", *((k,) if k else ())),
                                                  temperature=0.5).images) for k in range(3)]
    one = validation_scores(StrokesGanConfig(progress=False), bench, name, learner, None, 0.5)
    three = validation_scores(StrokesGanConfig(val_draws=3, progress=False), bench, name, learner, None, 0.5)
    assert one == {"fid": sets[0]["fid"], "variety": sets[0]["variety"]}
    assert three["fid"] == pytest.approx(np.mean([s["fid"] for s in sets]), rel=1e-12)
    assert three["variety"] == pytest.approx(np.mean([s["variety"] for s in sets]), rel=1e-12)
    assert len({s["fid"] for s in sets}) == 3  # three different sets of strokes


def test_selection_against_training_and_validation_strokes_is_their_pooled_fid_and_variety(bench):
    """``select_reference = "train+validation"``: FID and variety of any number of written strokes
    against the training and validation strokes together (the same numbers as the metrics on the
    concatenated features); the validation reference keeps its equal-count check."""
    from studies.metrics import fid
    from studies.strokes.bench import SELECTION_REFERENCES
    name = "short_left_falling"
    images = bench.train.of("long_left_falling").images[:70]  # any strokes will do
    fw = bench.features(images)
    pooled = np.concatenate([bench.features(bench.train.of(name).images),
                             bench.features(bench.validation.of(name).images)])
    assert len(pooled) == len(bench.train.of(name)) + bench.n_validation(name)
    got = bench.validate(name, images, "train+validation")
    assert got["fid"] == pytest.approx(fid(fw, pooled, allow_unequal=True), rel=1e-9)
    assert got["variety"] == pytest.approx(variety(fw, pooled, allow_unequal=True), rel=1e-9)
    # real strokes of the type score near the floor and near 1, another type far from both
    own = bench.validate(name, bench.test.of(name).images[:70], "train+validation")
    assert own["fid"] < got["fid"] / 3 and 0.85 < own["variety"] < 1.15
    with pytest.raises(ValueError, match="validation compares"):
        bench.validate(name, images, "validation")
    with pytest.raises(ValueError, match="reference must be one of"):
        bench.validate(name, images, "test")
    assert "test" not in " ".join(SELECTION_REFERENCES)


def test_variety_compares_unequal_counts_only_when_asked():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(50, 8)), rng.normal(size=(400, 8))
    with pytest.raises(ValueError, match="equal counts"):
        variety(a, b)
    assert variety(a, b, allow_unequal=True) == pytest.approx(1.0, abs=0.1)  # the same law
    assert variety(np.zeros((50, 8)) + 1e-9 * rng.normal(size=(50, 8)), b, allow_unequal=True) < 1e-6


@pytest.mark.parametrize("study", [gan_study.StrokesGanConfig, lstm_study.StrokesLstmConfig])
def test_selection_settings_are_checked_by_name_before_any_work(study):
    from sim.config import ConfigError
    with pytest.raises(ConfigError, match="select_reference must be one of"):
        study(select_reference="test", progress=False)
    with pytest.raises(ConfigError, match="val_strokes"):
        study(select_reference="train+validation", val_strokes=1, progress=False)
    with pytest.raises(ConfigError, match="val_strokes"):
        study(select_reference="validation", val_strokes=200, progress=False)
    paper = study(select_reference="train+validation", val_strokes=200, paper=True, progress=False)
    assert (paper.select_reference, paper.val_strokes) == ("validation", 0)

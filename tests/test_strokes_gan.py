"""Paper 001's GAN calligraphy robot: networks, sampling, policy gradient, reduced training."""
import argparse
import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hitl.strokes.adversarial import Written, advantage
from hitl.strokes.gan import GanHyper, StrokeDiscriminator, StrokeGAN, StrokeGenerator, nearest_trajectory, \
    positions_to_xy, widths_to_pressure
from sim.fast_writer import FastWriter
from studies.strokes import cli as strokes_cli
from studies.strokes import gan as study
from studies.strokes.bench import prepare
from sim.strokes.types import PAPER_001_TYPES
from studies.strokes.config import load_config


@pytest.fixture(scope="module")
def bench():
    torch.set_num_threads(1)
    return prepare(per_type=400, seed=0, judge_seed=202, judge_epochs=8)


def _write(points: int = 5):
    """The fast writer for ``points`` points (G's T_N: GanHyper's 5, the study config's own)."""
    return FastWriter(n_points=points).write


def test_generator_outputs_eq1_softmaxes():
    hp = GanHyper()
    g = StrokeGenerator(hp)
    assert g.hidden.out_features == 128 * 5  # 128 T_N hidden neurons (section II-C)
    assert g.out.out_features == 784 * 5 + 20 * 5  # eq. 1: N_output = 784 T_N + R_N T_N
    pos, wid = g(torch.zeros(3, 128))
    assert pos.shape == (3, 5, 784) and wid.shape == (3, 5, 20)


def test_discriminator_is_784_128_1():
    d = StrokeDiscriminator()
    assert [tuple(p.shape) for p in d.parameters()] == [(128, 784), (128,), (1, 128), (1,)]
    assert d(torch.zeros(4, 1, 28, 28)).shape == (4,)


def test_positions_and_widths_map_exactly():
    idx = torch.tensor([0, 27, 28, 783, 14 * 28 + 3])
    np.testing.assert_array_equal(positions_to_xy(idx).numpy(), [[0.5, 0.5], [27.5, 0.5], [0.5, 1.5], [27.5, 27.5],
                                                                 [3.5, 14.5]])
    np.testing.assert_allclose(widths_to_pressure(torch.tensor([0, 9, 19]), 20).numpy(), [0.25, 2.5, 5.0])


def test_sampled_strokes_follow_the_softmaxes_and_log_prob_is_their_sum():
    gan = StrokeGAN(_write(), seed=0)
    with torch.no_grad():  # a generator that prefers pixel 100 and width 3 for every point
        gan.G.out.weight.zero_()
        gan.G.out.bias.zero_()
        gan.G.out.bias[torch.arange(5) * 784 + 100] = 6.0
        gan.G.out.bias[784 * 5 + torch.arange(5) * 20 + 3] = 4.0
    s = gan.sample(2000)
    p_pos = np.exp(6) / (np.exp(6) + 783)
    p_wid = np.exp(4) / (np.exp(4) + 19)
    assert (s.positions == 100).float().mean().item() == pytest.approx(p_pos, abs=0.02)
    assert (s.widths == 3).float().mean().item() == pytest.approx(p_wid, abs=0.02)
    # the trajectory the robot gets is the sampled pixel centres and width pressures
    np.testing.assert_allclose(s.trajectory[..., :2], positions_to_xy(s.positions).numpy())
    lp = gan.log_prob(s)
    pos_logits, wid_logits = gan.G(s.z)
    manual = sum(F.log_softmax(pos_logits[:, i], -1).gather(1, s.positions[:, i:i + 1]).squeeze(1)
                 + F.log_softmax(wid_logits[:, i], -1).gather(1, s.widths[:, i:i + 1]).squeeze(1) for i in range(5))
    torch.testing.assert_close(lp, manual)  # log prod_i G(z)_i (eqs. 7, 9)


@pytest.mark.slow
@pytest.mark.parametrize("baseline", ["none", "normalised"])
def test_policy_gradient_raises_the_probability_of_rewarded_strokes(baseline):
    """Eqs. 9-10 ascend the reward: reward strokes that start in the left half of the frame."""
    gan = StrokeGAN(_write(), GanHyper(lr_g=1e-3, baseline=baseline), seed=1)
    last = {}  # the reward sees the sampled trajectory, not the image

    def write_strokes(traj):
        last["traj"] = traj
        return Written(traj, np.zeros((len(traj), 1, 28, 28), np.float32), traj)

    gan.write_strokes = write_strokes
    gan.reward = lambda imgs: torch.as_tensor((last["traj"][:, 0, 0] < 14).astype(np.float32))
    gen = torch.Generator().manual_seed(5)
    before = (gan.sample(1000, gen=gen).trajectory[:, 0, 0] < 14).mean()
    for _ in range(100):  # at 60 steps "normalised" reaches about 0.82-0.84 (any seed): too near 0.8
        gan.g_step()
    after = (gan.sample(1000, gen=gen).trajectory[:, 0, 0] < 14).mean()
    assert before == pytest.approx(0.5, abs=0.06)
    assert after > 0.7  # from 0.5: the rewarded side gains clearly (the exact share is training's)


def test_batch_baselines_keep_the_order_of_the_rewards():
    r = torch.tensor([0.1, 0.4, 0.2, 0.9])
    assert torch.equal(advantage(r, "none"), r)  # eq. 9 as printed
    mean, norm = advantage(r, "mean"), advantage(r, "normalised")
    assert float(mean.mean()) == pytest.approx(0.0, abs=1e-7) and float(norm.std()) == pytest.approx(1.0, abs=1e-5)
    assert torch.equal(mean.argsort(), r.argsort()) and torch.equal(norm.argsort(), r.argsort())


@pytest.mark.slow
def test_the_study_runs_as_a_module():
    out = subprocess.run([sys.executable, "-m", "studies.strokes.gan", "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert "python -m studies.strokes.gan" in out and "--epoch-scale" in out


def test_bad_stroke_type_in_the_study_config_lists_valid_names(tmp_path):
    with pytest.raises(SystemExit):
        study.main(["--types", "horizontal,vertical_hook", "--out", str(tmp_path)])
    with pytest.raises(study.ConfigError) as err:
        study.StrokesGanConfig(types="dot")
    for name in ("horizontal", "short_left_falling", "horizontal_left_falling", "right_falling",
                 "long_left_falling", "vertical_turn_right_hook", "horizontal_hook"):
        assert name in str(err.value)


def test_config_file_and_command_line_override_defaults(tmp_path):
    cfgfile = tmp_path / "gan.toml"
    cfgfile.write_text('[strokes_gan]\nepoch_scale = 0.5\nlr_g = 0.001\ntypes = "horizontal"\n')
    fields = study.StrokesGanConfig.__dataclass_fields__
    args = argparse.Namespace(config=str(cfgfile), **{f: None for f in fields})
    args.lr_g = "0.002"
    cfg = load_config(study.StrokesGanConfig, args, "strokes_gan")
    assert cfg.epoch_scale == 0.5 and cfg.lr_g == 0.002 and cfg.type_list == ("horizontal",)
    assert cfg.epochs_for("horizontal") == 2500  # half the paper's 5,000 (section III-B)
    default = study.StrokesGanConfig()
    assert default.type_list == PAPER_001_TYPES  # paper 001's six strokes
    # a twentieth of the paper's 5,000-18,000, at least 800
    assert [default.epochs_for(n) for n in default.type_list] == [800, 800, 800, 800, 800, 900]
    assert study.StrokesGanConfig(epochs=7).epochs_for("right_falling") == 7
    assert len(study.StrokesGanConfig(types="all").type_list) == 7
    # G writes six points (ours, measured: README); the paper's five are one option away
    assert default.T_N == 6 and default.hyper().T_N == 6 and GanHyper().T_N == 5
    assert study.StrokesGanConfig(paper=True).hyper().T_N == 5
    assert default.kl_to_start == 1.0 and default.hyper().kl_to_start == 1.0  # KL control on (README)
    assert study.StrokesGanConfig(paper=True).hyper().kl_to_start == 0.0
    assert study.StrokesGanConfig(T_N=5).hyper().T_N == 5
    # the vertical-turn-right-hook writes eight (measured: README), the others T_N; the paper none of ours
    assert [default.hyper(n).T_N for n in default.type_list] == [6, 6, 6, 6, 6, 8]
    assert default.subpixel == 3 and default.hyper("horizontal").subpixel == 3
    assert default.temperature_list == (1.0, 0.25, 0.1)
    # the two left-falling and the right-falling strokes clone for 2,000 steps, the others 1,000 (measured: README)
    assert [default.imitation_for(n) for n in default.type_list] == [1000, 2000, 1000, 2000, 2000, 1000]
    paper = study.StrokesGanConfig(paper=True)
    assert [paper.hyper(n).T_N for n in paper.type_list] == [5] * 6 and paper.hyper("horizontal").subpixel == 1


def test_points_per_type_are_checked_before_any_work_and_reach_g():
    cfg = study.StrokesGanConfig(T_N_types="horizontal:4,short left-falling:7", types="horizontal,right_falling")
    assert cfg.points_for("horizontal") == 4 and cfg.points_for("short_left_falling") == 7
    assert cfg.points_for("right_falling") == 6
    assert study.paper_points(cfg) == " (the horizontal 4; paper 001: 5)"  # only the types it trains
    assert study.paper_points(study.StrokesGanConfig(T_N=5, T_N_types="")) == ""
    for spec, message in (("horizontal", "must look like 'stroke_type:k'"), ("horizontal:x", "must be an integer"),
                          ("horizontal:0", "must be >= 1"), ("dot:3", "vertical_turn_right_hook")):
        with pytest.raises(study.ConfigError, match=message):
            study.StrokesGanConfig(T_N_types=spec)
    with pytest.raises(SystemExit):
        study.main(["--T-N-types", "horizontal:0"])


def test_cloning_steps_per_type_are_checked_before_any_work_and_reach_the_cloning(bench):
    """``imitation_types``: a type's own behaviour-cloning steps; the other types keep
    ``imitation``, the paper and ``imitation`` 0 clone none, and a bad spec stops the study by name."""
    cfg = study.StrokesGanConfig(types="horizontal,right_falling", epochs=2, checkpoints=1, n_eval=40,
                                 imitation=4, imitation_types="right_falling:9", progress=False)
    assert (cfg.imitation_for("right_falling"), cfg.imitation_for("horizontal")) == (9, 4)
    steps = {n: study.train_type(cfg, bench, n, study.robot_for(cfg))["imitation"]["steps"] for n in cfg.type_list}
    assert steps == {"horizontal": 4, "right_falling": 9}
    assert "the right_falling 9" in study.lever_line(cfg)
    assert study.StrokesGanConfig(paper=True, imitation_types="right_falling:9").imitation_for("right_falling") == 0
    assert study.StrokesGanConfig(imitation=0, kl_to_start=0).imitation_for("short_left_falling") == 0  # none clones
    with pytest.raises(SystemExit):
        study.main(["--imitation-types", "right_falling:0"])


@pytest.mark.slow
def test_same_seed_same_numbers(bench):
    kw = dict(types="right_falling", epochs=6, checkpoints=2, n_eval=40, progress=False, minibatch_kernels=4,
              diversity=0.5, direction=0.5, ema=0.9, select="validation", imitation=30,
              imitation_weight=0.1, imitation_types="")  # every lever on (and every type's 30 cloning steps)
    cfg = study.StrokesGanConfig(**kw)
    a = study.train_type(cfg, bench, "right_falling", study.robot_for(cfg))
    b = study.train_type(cfg, bench, "right_falling", study.robot_for(cfg))
    assert a["history"] == b["history"]
    assert [c["fid"] for c in a["checkpoints"]] == [c["fid"] for c in b["checkpoints"]]
    assert a["chosen"] == b["chosen"]
    np.testing.assert_array_equal(a["final"].images, b["final"].images)
    np.testing.assert_array_equal(a["kept"].points, b["kept"].points)
    c = study.train_type(study.StrokesGanConfig(**{**kw, "seed": 1}), bench, "right_falling", study.robot_for(cfg))
    assert c["history"]["d_loss"] != a["history"]["d_loss"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["horizontal", "vertical_turn_right_hook"])
def test_training_writes_strokes_of_the_target_type_and_fid_falls(bench, name):
    """Reduced Algorithm 1 (250 epochs at a higher learning rate than the study's default)."""
    cfg = study.StrokesGanConfig(types=name, epochs=250, lr_g=1e-3, checkpoints=2, n_eval=100, progress=False,
                                 ema=0.0, imitation=0, kl_to_start=0.0)  # G itself, no average, from scratch
    r = study.train_type(cfg, bench, name, study.robot_for(cfg))
    first, last = r["checkpoints"][0], r["checkpoints"][-1]
    assert first["iteration"] == 0 and last["iteration"] == 250 and last["generator"] == "G"
    assert first["accuracy"] < 0.35  # untrained: a random zigzag is no stroke type in particular
    assert last["accuracy"] > 0.7  # chance is 1/6
    # final / untrained FID over seeds 0-3: horizontal 0.01-0.08, the hook 0.19-0.54 (it collapses
    # onto a few on-type strokes, whose FID stays high); another CPU is as another seed, so the bound
    # sits well above the seeds' spread: FID falls, by a fifth at least
    assert last["fid"] < 0.8 * first["fid"]
    assert r["history"]["d_real"][-1] > 0.5  # D learnt what real strokes look like


@pytest.mark.slow
def test_study_runs_end_to_end_and_writes_its_report(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(strokes_cli, "prepare", lambda *a, **k: bench)  # start_study reuses the bench
    cfg = study.StrokesGanConfig(types="horizontal,right_falling", epochs=8, checkpoints=2, n_eval=30,
                                 out=str(tmp_path), progress=False, ema=0.9, select="validation", imitation=20,
                                 imitation_types="")
    f = study.run_study(cfg)
    for name in ("report.md", "summary.csv", "checkpoints.csv", "history.csv", "stages.png", "discriminator.png",
                 "final_samples.png", "fid.png", "findings.json", "config.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert [s["stroke_type"] for s in f["summary"]] == ["horizontal", "right_falling"]
    found = json.loads((tmp_path / "findings.json").read_text())
    s = found["summary"][0]
    assert s["epochs"] == 8 and s["chosen_generator"] in ("G", "EMA") and 0 <= s["chosen_epoch"] <= 8
    for key in ("variety", "distinct_of_64", "thickness_ratio", "thickness_r", "direction", "entropy_given_z",
                "fid_start", "imitation_loss_first", "imitation_loss_last"):
        assert key in s, key
    assert set(found["goals"]["horizontal"]) == {"fid_over_floor", "variety", "thickness"}
    assert {"G_last", "EMA_best_val", "kept"} <= set(found["selection"][0])
    assert found["cpu_seconds"] > 0
    report = (tmp_path / "report.md").read_text()
    assert "KanjiVG" in report and "G writes T_N = 6 points (paper 001: 5)" in report


@pytest.mark.slow
def test_d_pretrain_teaches_d_the_cloned_strokes_before_the_first_g_step(bench):
    """SeqGAN's pre-training of D: after 60 d-steps on the cloned G's strokes, D's first epoch
    already tells real strokes from written ones; without them it starts at chance."""
    gaps = {}
    for d_pretrain in (0, 60):
        cfg = study.StrokesGanConfig(types="right_falling", epochs=1, checkpoints=1, n_eval=30, progress=False,
                                     imitation=30, imitation_types="", imitation_samples=4, d_pretrain=d_pretrain)
        h = study.train_type(cfg, bench, "right_falling", study.robot_for(cfg))["history"]
        gaps[d_pretrain] = h["d_real"][0] - h["d_fake"][0]
    assert abs(gaps[0]) < 0.05 and gaps[60] > 0.2, gaps
    assert study.StrokesGanConfig(paper=True, d_pretrain=100).d_pretrain == 0
    with pytest.raises(study.ConfigError, match="d_pretrain"):
        study.StrokesGanConfig(d_pretrain=-1)


@pytest.mark.slow
def test_two_worker_processes_give_the_numbers_of_one(bench, tmp_path, monkeypatch):
    """The types trained in two spawned processes (the default) equal one process's, and their
    CPU time is counted."""
    monkeypatch.setattr(strokes_cli, "prepare", lambda *a, **k: bench)
    found = []
    for workers in (1, 2):
        cfg = study.StrokesGanConfig(types="horizontal,right_falling,short_left_falling", epochs=6, checkpoints=2,
                                     n_eval=30, out=str(tmp_path / f"w{workers}"), progress=workers == 2,
                                     imitation=10, imitation_types="", imitation_samples=4, workers=workers)
        found.append(study.run_study(cfg))
    one, two = found
    assert [s["stroke_type"] for s in two["summary"]] == ["horizontal", "right_falling", "short_left_falling"]
    drop = ("seconds",)
    assert [{k: v for k, v in s.items() if k not in drop} for s in one["summary"]] == \
        [{k: v for k, v in s.items() if k not in drop} for s in two["summary"]]
    assert (tmp_path / "w1" / "checkpoints.csv").read_text() == (tmp_path / "w2" / "checkpoints.csv").read_text()
    assert two["cpu_seconds"] > 0.9 * one["cpu_seconds"]  # the workers' CPU time counts (the same training)
    with pytest.raises(study.ConfigError, match="workers"):
        study.StrokesGanConfig(workers=0)


def test_the_convolutional_discriminator_is_an_option_and_the_paper_keeps_the_mlp():
    from hitl.strokes.lstm import CnnDiscriminator
    gan = StrokeGAN(FastWriter(n_points=5).write, GanHyper(d_arch="cnn"), seed=0)
    assert isinstance(gan.D, CnnDiscriminator) and gan.D(torch.zeros(3, 1, 28, 28)).shape == (3,)
    assert isinstance(StrokeGAN(FastWriter(n_points=5).write, seed=0).D, StrokeDiscriminator)
    assert study.StrokesGanConfig(paper=True, d_arch="cnn").hyper().d_arch == "mlp"
    with pytest.raises(study.ConfigError, match="d_arch"):
        study.StrokesGanConfig(d_arch="resnet")
    with pytest.raises(ValueError, match="d_arch"):
        GanHyper(d_arch="resnet")


def test_policy_kl_is_the_softmaxes_kl_summed_over_the_points():
    """KL(G(z) || G_ref(z)) of eqs. 2-3's softmaxes, in closed form: against a uniform reference
    each point contributes log K - H(p), and a policy against itself 0."""
    pos = torch.zeros(2, 5, 784)
    pos[:, :, 100] = 6.0
    wid = torch.zeros(2, 5, 20)
    wid[:, :, 3] = 4.0
    uniform = (torch.zeros_like(pos), torch.zeros_like(wid))

    def kl_to_uniform(peak, k):
        p = np.full(k, 1.0)
        p[0] = np.exp(peak)
        p /= p.sum()
        return np.log(k) + (p * np.log(p)).sum()

    expected = 5 * (kl_to_uniform(6.0, 784) + kl_to_uniform(4.0, 20))
    np.testing.assert_allclose(StrokeGAN.policy_kl((pos, wid), uniform).numpy(), [expected, expected], rtol=1e-5)
    assert torch.allclose(StrokeGAN.policy_kl((pos, wid), (pos, wid)), torch.zeros(2), atol=1e-6)


@pytest.mark.slow
def test_kl_to_start_holds_g_near_its_start_while_the_reward_is_noise():
    """A D at chance gives rewards that are noise; the normalised advantage and Adam make full
    steps of it and walk G away from where it started.  The KL penalty holds G there."""
    drift = {}
    for weight in (0.0, 1.0):
        gan = StrokeGAN(_write(), GanHyper(lr_g=5e-4, kl_to_start=weight), seed=2)
        noise = torch.Generator().manual_seed(9)
        gan.write_strokes = lambda traj: Written(traj, np.zeros((len(traj), 1, 28, 28), np.float32), traj)
        gan.reward = lambda imgs, noise=noise: torch.rand(len(imgs), generator=noise)
        gan.imitate(np.random.default_rng(0).uniform(1, 27, (8, 5, 3)), steps=0)  # G as it is: the "clone"
        start = gan.start_policy() if weight else copy.deepcopy(gan.G)
        for _ in range(150):
            gan.g_step()
        z = gan.noise(256, torch.Generator().manual_seed(3))
        with torch.no_grad():
            drift[weight] = float(StrokeGAN.policy_kl(gan.G(z), start(z)).mean())
    assert drift[1.0] < 0.3 * drift[0.0], drift  # measured 0.09 against 0.45
    assert study.StrokesGanConfig(paper=True, kl_to_start=1.0).kl_to_start == 0.0
    with pytest.raises(study.ConfigError, match="kl_to_start"):
        study.StrokesGanConfig(kl_to_start=-1.0)
    with pytest.raises(study.ConfigError, match="imitation 0 clones none: set kl_to_start 0"):
        study.StrokesGanConfig(imitation=0)
    assert study.StrokesGanConfig(imitation=0, kl_to_start=0).kl_to_start == 0
    with pytest.raises(RuntimeError, match="call imitate"):
        StrokeGAN(_write(), GanHyper(kl_to_start=1.0), seed=0).start_policy()


def test_subpixel_cells_place_points_inside_their_pixel_exactly():
    """With ``subpixel`` S a point is the centre of one of its pixel's S x S cells (row-major)."""
    idx = torch.tensor([0, 14 * 28 + 3, 783])
    cell = torch.tensor([0, 5, 8])  # S = 3: top-left; row 1, column 2; bottom-right
    np.testing.assert_allclose(positions_to_xy(idx, cell, 3).numpy(),
                               [[1 / 6, 1 / 6], [3 + 5 / 6, 14.5], [27 + 5 / 6, 27 + 5 / 6]], rtol=1e-6)
    assert torch.equal(positions_to_xy(idx, cell, 1), positions_to_xy(idx))  # S = 1: eq. 2's centres
    t = np.array([[[3.2, 27.99, 0.26], [-4.0, 30.0, 9.0], [14.5, 0.01, 2.5]]], np.float32)
    np.testing.assert_allclose(nearest_trajectory(t, 20, 3)[0, :, :2],
                               [[19 / 6, 27 + 5 / 6], [1 / 6, 27 + 5 / 6], [14.5, 1 / 6]], rtol=1e-6)
    np.testing.assert_array_equal(nearest_trajectory(t, 20, 1), nearest_trajectory(t, 20))
    with pytest.raises(ValueError, match="subpixel"):
        GanHyper(subpixel=0)


def test_subpixel_cells_are_a_third_softmax_in_sampling_log_prob_kl_and_cloning():
    hp = GanHyper(subpixel=3)
    g = StrokeGenerator(hp)
    assert g.out.out_features == (784 + 20 + 9) * 5  # eq. 1 plus T_N softmaxes over 9 cells
    assert [h.shape for h in g(torch.zeros(2, 128))] == [(2, 5, 784), (2, 5, 20), (2, 5, 9)]
    gan = StrokeGAN(_write(), hp, seed=0)
    with torch.no_grad():  # every point prefers pixel 100, width 3 and cell 7
        gan.G.out.weight.zero_()
        gan.G.out.bias.zero_()
        gan.G.out.bias[torch.arange(5) * 784 + 100] = 6.0
        gan.G.out.bias[784 * 5 + torch.arange(5) * 20 + 3] = 4.0
        gan.G.out.bias[804 * 5 + torch.arange(5) * 9 + 7] = 3.0
    s = gan.sample(2000)
    assert (s.cells == 7).float().mean().item() == pytest.approx(np.exp(3) / (np.exp(3) + 8), abs=0.02)
    np.testing.assert_allclose(s.trajectory[..., :2], positions_to_xy(s.positions, s.cells, 3).numpy())
    pos, wid, cell = gan.G(s.z)
    manual = sum(F.log_softmax(lg, -1).gather(-1, a[..., None]).squeeze(-1)
                 for lg, a in ((pos, s.positions), (wid, s.widths), (cell, s.cells))).sum(-1)
    torch.testing.assert_close(gan.log_prob(s), manual)  # the cells' probabilities join eq. 7's product
    uniform = tuple(torch.zeros_like(h) for h in (pos, wid, cell))
    with_cells = StrokeGAN.policy_kl((pos, wid, cell), uniform)
    without = StrokeGAN.policy_kl((pos, wid), uniform[:2])
    h_cell = -(F.softmax(cell, -1) * F.log_softmax(cell, -1)).sum(-1).sum(-1)
    torch.testing.assert_close(with_cells - without, 5 * np.log(9) - h_cell)  # log K - H per cell softmax
    # cloning's targets: the demonstrations' cells, and they write back to nearest_trajectory's points
    demos = np.random.default_rng(1).uniform(-1, 29, (30, 5, 3)).astype(np.float32)
    pos_t, wid_t, cell_t = gan.demonstration_data(demos)
    near = nearest_trajectory(demos, 20, 3)
    np.testing.assert_allclose(positions_to_xy(pos_t, cell_t, 3).numpy(), near[..., :2], rtol=1e-6)
    np.testing.assert_allclose(widths_to_pressure(wid_t, 20).numpy(), near[..., 2], rtol=1e-6)
    table = gan.demonstration_log_prob_table((pos_t, wid_t, cell_t), torch.arange(4), s.z[:3])
    pairs = gan.demonstration_log_prob((pos_t, wid_t, cell_t), torch.arange(4).repeat(3),
                                       s.z[:3].repeat_interleave(4, 0))
    torch.testing.assert_close(table, pairs.view(3, 4))


def test_the_study_offers_subpixel_cells_and_the_paper_keeps_pixel_centres():
    cfg = study.StrokesGanConfig(subpixel=3)
    assert cfg.hyper().subpixel == 3
    assert study.subpixel_words(cfg) == " on a 84x84 grid (a 3x3 cell of each pixel; paper 001: pixel centres)"
    assert study.subpixel_words(study.StrokesGanConfig(subpixel=1)) == ""
    assert study.StrokesGanConfig(subpixel=3, paper=True).hyper().subpixel == 1
    with pytest.raises(study.ConfigError, match="subpixel"):
        study.StrokesGanConfig(subpixel=0)

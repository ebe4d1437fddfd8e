"""Paper 002's LSTM closed-loop writer: the loop through the camera, the likelihoods, training."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from hitl.strokes.lstm import CnnDiscriminator, LstmHyper, StrokeLSTMGAN, gaussian_log_prob
from sim.strokes.loop_camera import LoopCamera
from studies.strokes import cli as strokes_cli
from studies.strokes import lstm as study
from studies.strokes.bench import prepare
from studies.strokes.training import make_robot


@pytest.fixture(scope="module")
def bench():
    torch.set_num_threads(1)
    return prepare(per_type=400, seed=0, judge_seed=202, judge_epochs=8)


def _learner(bench, name="vertical_turn_right_hook", k=5, robot=None, **hp):
    robot = robot or make_robot("fast")
    return StrokeLSTMGAN(robot, bench.mean_image(name), k, LstmHyper(**hp), seed=0), robot


def test_the_loop_closes_through_the_camera(bench):
    """Each loop's input is the camera's image of what the robot wrote in the loops before it,
    and it is what the LSTM actually read (its likelihoods are recomputed from these images)."""
    gan, robot = _learner(bench)
    r = gan.rollout(8)
    cam = LoopCamera()
    assert r.points.shape == (8, 5, 3) and r.inputs.shape == (8, 5, 1, 28, 28)
    assert not r.inputs[:, 0].any()  # p_0: a blank image
    for i in range(1, 5):
        written = robot(r.points[:, :i])  # eq. 9: M_0 .. M_{i-1} written by the robot
        np.testing.assert_array_equal(r.inputs[:, i], cam(written.tip_paths))
        np.testing.assert_array_equal(r.frames[:, i - 1], r.inputs[:, i])
    ink1, ink2 = r.inputs[:, 1].reshape(8, -1).sum(1), r.inputs[:, 2].reshape(8, -1).sum(1)
    # ink never shrinks, and grows unless the second point lands inside the first one's dot
    assert (ink2 >= ink1).all() and (ink2 > ink1).mean() > 0.5
    whole = robot(r.points)
    np.testing.assert_array_equal(r.images, whole.images)  # D sees W(.) of the whole stroke (eq. 10)
    # replay the LSTM on the recorded images: the same means, hence the same likelihoods
    noise = torch.Generator().manual_seed(99)
    r = gan.rollout(8, gen=noise)
    z = torch.randn(8, 784, generator=torch.Generator().manual_seed(99))
    with torch.no_grad():
        h, c = gan.G.initial_state(gan.mean_image, z)
        lp = 0
        for i in range(5):
            mean, h, c = gan.G.step(torch.as_tensor(r.inputs[:, i]), h, c)
            lp = lp + gaussian_log_prob(torch.as_tensor(r.points[:, i]), mean, gan.std)
    torch.testing.assert_close(lp, r.log_prob)


def test_what_the_robot_writes_changes_what_the_lstm_does_next(bench):
    """A robot that writes everything 6 units to the right gives the LSTM other inputs, hence
    other points from the second loop on (same noise); the first point cannot differ."""
    gan, robot = _learner(bench, k=3)

    def shifted(xi):
        xi = np.array(xi, np.float32)
        xi[..., 0] += 6.0
        return robot(xi)

    a = gan.rollout(6, gen=torch.Generator().manual_seed(3), deterministic=True)
    gan.write = shifted
    b = gan.rollout(6, gen=torch.Generator().manual_seed(3), deterministic=True)
    np.testing.assert_array_equal(a.points[:, 0], b.points[:, 0])
    assert not np.array_equal(a.inputs[:, 1], b.inputs[:, 1])
    assert np.abs(a.points[:, 1:] - b.points[:, 1:]).max() > 1e-4


def test_h0_comes_from_the_class_mean_image(bench):
    a, _ = _learner(bench, "horizontal")
    b, _ = _learner(bench, "vertical_turn_right_hook")
    ra = a.rollout(4, gen=torch.Generator().manual_seed(1), deterministic=True)
    rb = b.rollout(4, gen=torch.Generator().manual_seed(1), deterministic=True)
    assert np.abs(ra.points[:, 0] - rb.points[:, 0]).max() > 1e-4  # same weights, other h_0


def test_gaussian_log_prob_is_eq3_with_identity_covariance():
    x, m = torch.randn(10, 3), torch.randn(10, 3)
    for sigma in (1.0, 0.5, torch.tensor([1.0, 1.0, 0.15])):
        ref = torch.distributions.Normal(m, sigma).log_prob(x).sum(-1)
        torch.testing.assert_close(gaussian_log_prob(x, m, sigma), ref)


def test_discriminator_has_two_convolutions_to_320_features():
    d = CnnDiscriminator()
    x = torch.zeros(2, 1, 28, 28)
    feat = torch.nn.functional.max_pool2d(d.conv2(torch.nn.functional.max_pool2d(d.conv1(x), 2)), 2)
    assert feat.flatten(1).shape[1] == 320 and d.fc1.in_features == 320 and d(x).shape == (2,)


def test_means_lie_in_the_eq4_box(bench):
    gan, _ = _learner(bench, k=2)
    with torch.no_grad():
        h, c = gan.G.initial_state(gan.mean_image, torch.randn(50, 784) * 10)
        mean, _, _ = gan.G.step(torch.rand(50, 1, 28, 28), h, c)
    assert (mean >= 0).all() and (mean[:, :2] <= 28).all() and (mean[:, 2] <= 4).all()  # t = (28, 28, 4)


def test_the_papers_loops_are_two_for_simple_and_five_for_complex_strokes_and_ours_eight_for_all():
    assert set(study.parse_loops(study.DEFAULT_LOOPS).values()) == {8}
    assert study.StrokesLstmConfig(paper=True).loops == study.PAPER_LOOPS
    loops = study.parse_loops(study.PAPER_LOOPS)
    assert {n for n, k in loops.items() if k == 2} == {"horizontal", "short_left_falling", "right_falling"}
    assert {n for n, k in loops.items() if k == 5} == {"horizontal_left_falling", "long_left_falling",
                                                       "vertical_turn_right_hook", "horizontal_hook"}


@pytest.mark.slow
def test_the_study_runs_as_a_module():
    out = subprocess.run([sys.executable, "-m", "studies.strokes.lstm", "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert "python -m studies.strokes.lstm" in out and "--loop-view" in out


def test_the_default_types_are_paper_002s():
    cfg = study.StrokesLstmConfig()
    assert cfg.type_list == ("horizontal", "short_left_falling", "right_falling", "vertical_turn_right_hook",
                             "horizontal_hook")  # section 3.1, in its order
    assert cfg.loop_map["horizontal_hook"] == 8
    assert study.StrokesLstmConfig(types="horizontal hook").type_list == ("horizontal_hook",)


def test_bad_stroke_type_names_list_the_valid_ones():
    with pytest.raises(study.ConfigError) as err:
        study.StrokesLstmConfig(types="horizontal,hook")
    with pytest.raises(study.ConfigError) as err2:
        study.parse_loops(study.DEFAULT_LOOPS + ",dot:3")
    for e in (err, err2):
        for name in ("horizontal", "short_left_falling", "horizontal_left_falling", "right_falling",
                     "long_left_falling", "vertical_turn_right_hook", "horizontal_hook"):
            assert name in str(e.value)
    with pytest.raises(study.ConfigError, match="lacks"):
        study.parse_loops("horizontal:2")
    with pytest.raises(SystemExit):
        study.main(["--types", "vertical hook"])


@pytest.mark.slow
def test_same_seed_same_numbers(bench):
    cfg = study.StrokesLstmConfig(types="horizontal", epochs=5, checkpoints=2, n_eval=40, progress=False,
                                  minibatch_kernels=4, diversity=0.5, direction=0.5, ema=0.9, step_noise=4,
                                  select="validation", imitation=30, imitation_weight=0.1)  # every lever on
    robot = make_robot("fast")
    a = study.train_type(cfg, bench, "horizontal", robot)
    b = study.train_type(cfg, bench, "horizontal", robot)
    assert a["history"] == b["history"]
    assert [c["fid"] for c in a["checkpoints"]] == [c["fid"] for c in b["checkpoints"]]
    assert a["chosen"] == b["chosen"]
    np.testing.assert_array_equal(a["final"].points, b["final"].points)
    np.testing.assert_array_equal(a["kept"].points, b["kept"].points)


@pytest.mark.slow
@pytest.mark.parametrize("name, k", [("horizontal", 2), ("vertical_turn_right_hook", 5)])
def test_training_writes_strokes_of_the_target_type_and_fid_falls(bench, name, k):
    """Reduced Algorithm 1 of paper 002 (200 epochs at a higher learning rate than the default; the
    paper's loops, G sampled as trained)."""
    cfg = study.StrokesLstmConfig(types=name, epochs=200, lr_g=1e-3, lr_d=2e-4, checkpoints=2, n_eval=100,
                                  progress=False, ema=0.0, loops=study.PAPER_LOOPS,
                                  temperatures="1", imitation=0)  # G itself, no moving average, from scratch
    assert cfg.loop_map[name] == k
    r = study.train_type(cfg, bench, name, make_robot("fast"))
    first, last = r["checkpoints"][0], r["checkpoints"][-1]
    assert last["generator"] == "G"
    assert first["accuracy"] < 0.35
    assert last["accuracy"] > 0.7  # chance is 1/6
    assert last["fid"] < 0.5 * first["fid"]


def test_policy_kl_is_the_gaussians_closed_form_along_the_rollout(bench):
    """KL(N(a, s^2) || N(b, s^2)) = (a - b)^2 / (2 s^2) per coordinate, summed over the loops:
    zero for the start itself; a start whose f's output bias is shifted gives that closed form,
    with G_0 teacher-forced on the boards G wrote (same c_0 and step noise)."""
    learner, _ = _learner(bench, k=4, step_noise=3, kl_to_start=1.0, sigma=2.0, sigma_z=0.5)
    learner.imitate(np.zeros((4, 4, 3), np.float32) + 5.0, steps=0)  # G as it is: the "clone"
    r = learner.rollout(8, grad=True)
    kl = learner.policy_kl(r)
    assert kl.shape == (8,) and torch.allclose(kl, torch.zeros(8), atol=1e-10)
    with torch.no_grad():
        learner.G_start.f[-1].bias += torch.tensor([0.3, -0.2, 0.1])
    r = learner.rollout(8, grad=True, gen=torch.Generator().manual_seed(4))
    with torch.no_grad():  # G_0's means by hand, loop by loop, on G's own inputs
        h, c = learner.G_start.initial_state(learner.mean_image, r.noise)
        expected = torch.zeros(8)
        for i in range(4):
            m0, h, c = learner.G_start.step(torch.as_tensor(r.inputs[:, i]), h, c, torch.as_tensor(r.step_noise[:, i]))
            expected += (((r.means[:, i] - m0) / torch.tensor([2.0, 2.0, 0.5])) ** 2 / 2).sum(1)
    kl = learner.policy_kl(r)
    assert float(kl.min()) > 0 and torch.allclose(kl, expected, rtol=1e-5)
    kl.mean().backward()  # the gradient reaches G through its means
    assert learner.G.f[-1].bias.grad.abs().sum() > 0 and learner.G_start.f[-1].bias.grad is None
    assert study.StrokesLstmConfig(kl_to_start=0.5).hyper().kl_to_start == 0.5
    assert study.StrokesLstmConfig(paper=True, kl_to_start=0.5).hyper().kl_to_start == 0.0
    with pytest.raises(study.ConfigError, match="imitation 0 clones none"):
        study.StrokesLstmConfig(kl_to_start=0.5, imitation=0)


def test_kl_to_start_holds_the_lstm_near_its_start_while_the_reward_is_noise(bench):
    """As for the GAN: D at chance, its rewards noise; the penalty holds the LSTM near its clone."""
    drift = {}
    for weight in (0.0, 1.0):
        learner, _ = _learner(bench, k=3, kl_to_start=weight, lr_g=1e-3)
        noise = torch.Generator().manual_seed(9)
        learner.reward = lambda imgs, noise=noise: torch.rand(len(imgs), generator=noise)
        learner.imitate(np.zeros((4, 3, 3), np.float32) + 5.0, steps=0)
        start = learner.start_policy()
        for _ in range(60):
            learner.g_step()
        learner.G_start = start  # measure both against the same frozen start
        drift[weight] = float(learner.policy_kl(learner.rollout(128, gen=torch.Generator().manual_seed(3))).mean())
    assert drift[1.0] < 0.3 * drift[0.0], drift  # measured 0.048 against 1.06 nats


def test_the_3dof_arm_writes_in_the_loop(bench):
    """``--writer arm``: paper 002's 3-DOF arm (closed-form IK) is the robot in the loop."""
    robot = make_robot("arm", "three_dof")
    try:
        gan, _ = _learner(bench, k=2, robot=robot)
        r = gan.rollout(3)
        written = robot(r.points[:, :1])
        assert robot.writers[1].arm == "three_dof"
        np.testing.assert_array_equal(r.inputs[:, 1], LoopCamera()(written.tip_paths))
        assert r.tip_paths.shape[1] > 2  # the arm's traced path, sub-sampled between the points
        assert r.images.shape == (3, 1, 28, 28)
    finally:
        robot.close()


@pytest.mark.slow
def test_study_runs_end_to_end_and_writes_its_report(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(strokes_cli, "prepare", lambda *a, **k: bench)  # start_study reuses the bench
    cfg = study.StrokesLstmConfig(types="short_left_falling,long_left_falling", epochs=6, checkpoints=2, n_eval=30,
                                  out=str(tmp_path), progress=False, loops=study.PAPER_LOOPS, imitation=20)
    _ = study.run_study(cfg)
    for name in ("report.md", "summary.csv", "checkpoints.csv", "history.csv", "loops.png", "stages.png",
                 "discriminator.png", "final_samples.png", "fid.png", "findings.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    found = json.loads((tmp_path / "findings.json").read_text())
    s = found["summary"]
    assert [r["loops_k"] for r in s] == [2, 5]
    assert all(r["chosen_temperature"] in (1.0, 0.5, 0.25, 0.1) for r in s)  # the default temperatures
    assert [r["fid_rewritten"] > r["fid_real_vs_real"] for r in s] == [True, True]
    assert all(0.0 <= r["direction"] <= 1.0 for r in s)
    assert set(found["goals"]["long_left_falling"]) == {"fid_over_floor", "variety", "thickness", "direction"}

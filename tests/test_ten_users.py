"""Regression test of the flagship study: a reduced ten-user protocol whose findings must hold.

3 users x 2 numerals x 2 seeds plus the discriminator-only runs, shortened training, fixed
seeds.  Asserts what paper 000 claims and what the study adds: inter-user FID above intra-user
FID, each oracle preferring its own model to the discriminator-only one, the discriminator-only
model closest to MNIST; and that the same seed gives the same numbers (with another number of
worker processes, which must not matter)."""
import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from sim.config import ConfigError
from hitl.runs import RunSpec
from oracles import load_panel
from studies.ten_users.cli import run_study
from studies.ten_users.config import StudyConfig
from studies.ten_users.train import true_utility_reward

REDUCED = dict(users="Ada,Ben,Eve", numerals="1,7", seeds="0,1", samples=300, groups=2,
               efficiency_users=1, efficiency_numerals=1, efficiency_rounds=4, permutations=500, progress=False)
HITL = HitlConfig(T=200, H=100, S=5, K=10, N=32, h_steps=10)
# the rulers' floors on this reduced study, below what it measured with the defaults (alpha_max 0.7):
# readability 0.971-0.993 per user, worst run's variety 0.543-0.758, H's agreement with the true
# utility 0.674-0.826; another CPU trains as another seed would, so each floor sits below the
# seeds' spread (the worst run's variety is the noisiest of the three)
READABLE, VARIED, AGREES = 0.90, 0.35, 0.55


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    findings = run_study(StudyConfig(out=str(out / "a"), workers=2, **REDUCED), HITL)
    return out, findings


@pytest.mark.slow
def test_styles_diverge_and_follow_their_users(reduced):
    out, f = reduced
    assert f["inter_user_fid"] > f["intra_user_fid"], (f["inter_user_fid"], f["intra_user_fid"])
    for user, w in f["win_rate_vs_nopref"].items():
        assert w > 0.5, (user, w)
    for name in ("report.md", "table3_fid.csv", "table2_survey.csv", "divergence_matrix.csv", "win_rates.csv",
                 "samples.png", "learning_curves.png", "query_efficiency.png", "divergence.png"):
        assert (out / "a" / name).exists(), name
    assert "Table 3" in (out / "a" / "report.md").read_text()


@pytest.mark.slow
def test_the_writing_stays_a_numeral_and_stays_varied(reduced):
    """The rulers on the reduced study: the independent reader's readability, each
    preference run's variety against the discriminator-only run and H's agreement with its
    user's true utility, above floors measured on it (with margin); the D-only run's variety
    against itself exactly 1."""
    out, f = reduced
    rows = (out / "a" / "rulers.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 * 2 * 2  # three users and the D-only model, two numerals, two seeds
    assert f["variety_vs_nopref"]["nopref"] == 1.0 and f["variety_vs_nopref_min"]["nopref"] == 1.0
    for user in ("Ada", "Ben", "Eve"):
        assert 0.0 <= f["readability_min"][user] <= f["readability"][user] <= 1.0
        assert f["readability"][user] >= READABLE, (user, f["readability"])
        assert f["variety_vs_nopref_min"][user] >= VARIED, (user, f["variety_vs_nopref_min"])
        assert f["h_accuracy"][user] >= AGREES, (user, f["h_accuracy"])
    assert "Does the writing stay a numeral" in (out / "a" / "report.md").read_text()


@pytest.mark.slow
def test_a_near_indifferent_users_model_stays_near_the_discriminator_only_one(tmp_path):
    """Quinn (the unseen panel's near-indifferent user, slant at weight 0.3) answers mostly Both:
    their model moves less far from the discriminator-only model than the model of Kai (the
    panel's first user, opinionated: thickness and slant at weight 2.5), and stays within the
    D-only model's own seed-to-seed spread (with half of it as margin).  Measured on an AMD EPYC
    machine: Quinn 55.0, Kai 72.8, the D-only seeds 59.3 apart (0.93x); Quinn alone in the study
    measured 0.73x on the Xeon and 1.07x on the AMD machine, so the spread bound is loose on
    purpose: the ordering against an opinionated user is the claim."""
    from pathlib import Path

    import oracles

    panel = str(Path(oracles.__file__).parent / "panels" / "unseen.toml")
    f = run_study(StudyConfig(out=str(tmp_path / "q"), workers=2, panel=panel, users="Kai,Quinn", numerals="1,7",
                              seeds="0,1", samples=300, groups=2, efficiency_users=0, permutations=100,
                              progress=False), HITL)
    moved, seeds = f["fid_to_nopref"], f["nopref_seed_fid"]
    assert moved["Quinn"] < moved["Kai"], (moved, seeds)
    assert moved["Quinn"] <= 1.5 * seeds, (moved, seeds)  # 0.93x here; 0.73x to 1.07x on other CPUs
    assert f["readability"]["Quinn"] >= READABLE and f["variety_vs_nopref_min"]["Quinn"] >= 0.6  # measured 0.98, 0.83


@pytest.mark.slow
def test_without_preference_model_is_closest_to_mnist(reduced):
    _, f = reduced
    t3 = f["table3"]
    mean_fid = {u: np.mean([t3[f"{u}/{d}"] for d in (1, 7)]) for u in ("nopref", "Ada", "Ben", "Eve")}
    # the paper's claim as a margin, not an argmin over four trained models: the discriminator-only
    # model is nearer MNIST than the preference models are on average (it is trained on MNIST alone)
    users = np.mean([mean_fid[u] for u in ("Ada", "Ben", "Eve")])
    assert mean_fid["nopref"] < users, mean_fid


@pytest.mark.slow
def test_same_seed_same_numbers_whatever_the_workers(reduced):
    out, f = reduced
    again = run_study(StudyConfig(out=str(out / "b"), workers=1, **REDUCED), HITL)
    keys = ("table3", "inter_user_fid", "intra_user_fid", "win_rate_vs_nopref", "h_accuracy", "answers")
    assert (json.dumps({k: f[k] for k in keys}, sort_keys=True)
            == json.dumps({k: again[k] for k in keys}, sort_keys=True))


def test_study_options_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="numerals"):
        StudyConfig(numerals="1,12")
    with pytest.raises(ConfigError, match="unknown user"):
        run_study(StudyConfig(users="Nobody", out=str(tmp_path)), HITL)
    with pytest.raises(ConfigError, match="reward"):
        StudyConfig(reward="perfect")
    with pytest.raises(ConfigError, match="a person"):
        StudyConfig(reward="oracle", human="Ada")


def test_the_upper_bound_ablation_rewards_each_run_by_its_users_true_utility(mnist):
    panel = {u.name: u for u in load_panel()}
    specs = [RunSpec("nopref/3", 3, preference=False), RunSpec("Ada/3", 3, user="Ada"), RunSpec("Gus/7", 7, user="Gus")]
    images = torch.as_tensor(np.stack([mnist.of(3)[:20], mnist.of(7)[:20]]))
    r = true_utility_reward(specs, panel)(images)
    assert r.shape == (2, 20)
    np.testing.assert_allclose(r[0].numpy(), panel["Ada"].utility(images[0].numpy(), 3), rtol=1e-6)
    np.testing.assert_allclose(r[1].numpy(), panel["Gus"].utility(images[1].numpy(), 7), rtol=1e-6)
    with pytest.raises(ConfigError, match="no utility for: Ada"):
        true_utility_reward(specs, {"Gus": panel["Gus"]})


def test_reward_oracle_trains_g_on_the_true_utilities(tmp_path):
    """The study wires the ablation through: same seeds, same answers asked of the same users,
    but G follows the true utility, so its writing (and Table 3) differs from the learned run."""
    tiny = dict(users="Ada", numerals="1", seeds="0,1", samples=16, efficiency_users=0, permutations=10,
                progress=False, workers=1)
    cfg = HitlConfig(T=16, H=6, S=2, K=4, N=16, h_steps=2)
    learned = run_study(StudyConfig(out=str(tmp_path / "learned"), **tiny), cfg)
    oracle = run_study(StudyConfig(out=str(tmp_path / "oracle"), reward="oracle", **tiny), cfg)
    assert learned["table3"]["nopref/1"] == oracle["table3"]["nopref/1"]  # no preference: no change
    assert learned["table3"]["Ada/1"] != oracle["table3"]["Ada/1"]
    assert "Upper-bound ablation" in (tmp_path / "oracle" / "report.md").read_text()


def test_one_seed_reports_the_inter_user_fid_and_says_why_there_is_no_ratio(tmp_path):
    """With one seed the intra-user noise is undefined: the report says so instead of a NaN
    ratio, and the inter-user FID (which one seed does define) is still reported."""
    tiny = dict(users="Ada,Ben", numerals="1", seeds="0", samples=16, efficiency_users=0, permutations=10,
                progress=False, workers=1)
    cfg = HitlConfig(T=16, H=6, S=2, K=4, N=16, h_steps=2)
    f = run_study(StudyConfig(out=str(tmp_path / "one"), **tiny), cfg)
    assert np.isfinite(f["inter_user_fid"]) and f["inter_user_fid"] > 0
    assert np.isnan(f["intra_user_fid"]) and np.isnan(f["divergence_ratio"])
    report = (tmp_path / "one" / "report.md").read_text()
    assert "needs at least two seeds" in report
    rows = (tmp_path / "one" / "divergence_by_numeral.csv").read_text().splitlines()
    assert float(rows[1].split(",")[1]) == pytest.approx(f["inter_user_fid"])


def test_the_writer_has_one_owner_and_a_conflicting_pair_is_refused(tmp_path, capsys):
    from studies.ten_users.cli import main

    for argv in (["--hitl-writer", "arm"], ["--writer", "arm", "--hitl-writer", "fast"]):
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--out", str(tmp_path / "x")])
        assert exc.value.code == 2 and "conflicts with --writer" in capsys.readouterr().err
    cfg = tmp_path / "study.toml"
    cfg.write_text('[study]\nwriter = "fast"\n[hitl]\nwriter = "arm"\n')
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(cfg), "--out", str(tmp_path / "y")])
    assert exc.value.code == 2 and "conflicts with --writer fast" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()  # refused before any work


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium(tmp_path, *args: str) -> subprocess.CompletedProcess:
    """Headless Chromium from the system's packages, with a fresh profile (the network is closed)."""

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI") == "true":  # CI installs it (.ci/run): there, a missing browser is a failure
            pytest.fail("no Chromium: .ci/run installs it (apt-get install -y chromium)")
        pytest.skip("no Chromium (apt-get install chromium to run this test)")
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"
    return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                          text=True, timeout=180, check=True)


@pytest.mark.slow
def test_report_html_renders_in_a_real_browser(reduced, tmp_path):
    """report.html, self-contained, opened by headless Chromium: a screenshot of the page, and
    the DOM after its script ran (the sortable headers) with the report's sections in it."""
    from PIL import Image

    out, f = reduced
    page = (out / "a" / "report.html").as_uri()
    shot = tmp_path / "report.png"
    chromium(tmp_path, "--window-size=1200,3000", f"--screenshot={shot}", page)
    image = Image.open(shot)
    assert image.size == (1200, 3000) and shot.stat().st_size > 50_000
    assert len(image.convert("L").getcolors(1 << 16)) > 50  # drawn: text, tables and figures, not a blank page
    dom = chromium(tmp_path, "--dump-dom", page).stdout
    for text in ("Ten-user study", "What the run cost", "Table 3: FID against MNIST", "Divergence of styles",
                 "Query efficiency", ">Ada<", ">Ben<", ">Eve<", f"{f['divergence_ratio']:.2f}"):
        assert text in dom, text
    assert 'title="sort"' in dom  # the page's script ran: its tables sort by a click on a header
    assert dom.count("data:image/png;base64,") == len(list((out / "a").glob("*.png"))) + len(
        list((out / "a" / "samples").glob("*.png")))


@pytest.mark.slow
def test_the_summary_tables_are_generated_from_the_findings(reduced, capsys):
    from studies.ten_users.summary import main

    out, f = reduced
    main([str(out / "a")])
    text = capsys.readouterr().out
    n = f["numerals"]
    assert f"| {f['nopref_smallest_fid_numerals']} of {n}" in text
    assert f"ratio {f['divergence_ratio']:.2f}" in text and f"p = {f['permutation']['p_value']:.2g}" in text
    wins = f["win_rate_vs_nopref"]
    assert f"(mean {np.mean(list(wins.values())):.2f})" in text
    total = sum(v for k, v in f["cpu_seconds"]["training_by_part"].items() if not k.startswith("preference: "))
    besides = f["cpu_seconds"]["groups_besides_training"]  # the groups' final samples, H's agreement, setup
    assert besides > 0
    total += besides + f["cpu_seconds"]["evaluation"] + f["cpu_seconds"]["report"]
    assert f"Cost: {total:,.0f} CPU-seconds" in text and f"H's agreement and setup {besides:,.0f}" in text
    assert "peak memory" in text and "on disk" in text
    read = {u: v for u, v in f["readability"].items() if u != "nopref"}
    assert "Readability (the independent kNN reader" in text
    assert f"{min(read.values()):.2f}-{max(read.values()):.2f}" in text
    with pytest.raises(SystemExit) as exc:
        main([str(out / "nowhere")])
    assert exc.value.code == 2 and "no such file" in capsys.readouterr().err


def test_progress_goes_to_stderr_as_plain_lines_and_changes_no_number(tmp_path, capfd):
    """Without a terminal: timestamped lines naming the group, its worker and the time left,
    then the evaluation and report phases; no carriage return, no escape sequence.  The
    numbers are those of the same study with --quiet."""
    tiny = dict(users="Ada", numerals="1", seeds="0", samples=16, efficiency_users=0, permutations=10, workers=1,
                groups=1, progress_every=4)
    cfg = HitlConfig(T=12, H=5, S=2, K=4, N=16, h_steps=2)
    shown = run_study(StudyConfig(out=str(tmp_path / "shown"), **tiny), cfg)
    err = capfd.readouterr().err
    quiet = run_study(StudyConfig(out=str(tmp_path / "quiet"), quiet=True, **tiny), cfg)
    assert capfd.readouterr().err == ""
    costs = ("wall_seconds", "cpu_seconds", "cost")
    assert json.dumps({k: v for k, v in shown.items() if k not in costs}, sort_keys=True, default=float) == json.dumps(
        {k: v for k, v in quiet.items() if k not in costs}, sort_keys=True, default=float)
    assert "\r" not in err and "\x1b" not in err
    lines = err.splitlines()
    assert lines and all(__import__("re").match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d ", ln) for ln in lines), lines
    marks = [ln for ln in lines if "group 1 of 1, worker 1: iteration" in ln]
    assert [ln.split("iteration ")[1].split(";")[0] for ln in marks] == ["4/12", "8/12", "12/12"], lines
    assert any("users Ada, without preference; numerals 1; seeds 0" in ln for ln in lines)
    assert any(ln.split(" ", 2)[2].startswith("evaluation: done in") for ln in lines)
    assert any(ln.split(" ", 2)[2].startswith("report: done in") for ln in lines)


def test_h_agreement_on_every_gap_on_the_pairs_the_user_decides_and_on_human_digits():
    """held_out_accuracy scores H on consecutive held-out pairs: every pair whose utilities
    differ, and (as studies.preference_bench) only those whose gap exceeds the Both threshold;
    human_writing_accuracy the latter on the run's human digits."""
    from types import SimpleNamespace

    from studies.ten_users.train import held_out_accuracy, human_writing_accuracy

    class Pref:  # run 0's H scores an image by its ink (as the user), run 1's prefers ink near 0.45
        def scores(self, images):
            ink = images.flatten(2).mean(2)
            return torch.stack([ink[0], -(ink[1] - 0.45) ** 2])

        def accuracy(self, p, left, right, target):
            s = self.scores(torch.as_tensor(np.stack([np.concatenate([left, right])] * 2)))[p].numpy()
            return float(((s[:len(left)] > s[len(left):]) == target).mean())

        def accuracies(self, tests):
            return [None if t is None else self.accuracy(p, *t) for p, t in enumerate(tests)]

    class Ink:  # utility: mean intensity
        both_threshold = 0.1

        def utility(self, x, numeral):
            return x.reshape(len(x), -1).mean(1)

    levels = [0.2, 0.2, 0.4, 0.45, 0.1, 0.4, 0.9, 0.4]  # gaps 0, -0.05 (Both), -0.3, 0.5
    one = torch.stack([torch.full((1, 28, 28), v) for v in levels])
    held = [one, one]
    algo = SimpleNamespace(pref_idx=[0, 1], pref=Pref(), real=held)
    specs = [RunSpec("ink/3", 3, user="ink"), RunSpec("ink/4", 4, user="ink")]
    any_gap, decided = held_out_accuracy(algo, specs, {"ink": Ink()}, held)
    # run 1: right on the Both pair (0.45 over 0.4) and on 0.4 over 0.1, wrong on 0.4 over 0.9
    assert any_gap == {"ink/3": 1.0, "ink/4": pytest.approx(2 / 3)} and decided == {"ink/3": 1.0, "ink/4": 0.5}
    assert held_out_accuracy(algo, specs, {}, held) == ({}, {})  # a person, not an oracle: not scored
    assert human_writing_accuracy(algo, specs, {"ink": Ink()}, 6) == {"ink/3": 1.0, "ink/4": 1.0}  # one decided pair
    assert human_writing_accuracy(algo, specs, {"ink": Ink()}, 4) == {}  # none decided among the first 4

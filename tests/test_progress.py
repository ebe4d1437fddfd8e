"""What a person sees while the learner trains: progress lines and bars, the time left, and the
training curves through TorchRL's loggers; none of it changes a number."""
import csv
import io
import json
import re
import time

import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from hitl.curves import TrainingCurves, check_logger
from hitl.progress import LATE_COST_PRIOR, RECORD, Costs, ProgressRecord, Record, read_record, seconds_left
from hitl.runs import RunSpec, describe_runs
from hitl.train import Algorithm2
from sim.config import ConfigError
from sim.progress import Phase, display_mode, duration, stamp_line
from studies.ten_users.plan import GroupJob
from studies.ten_users.progress import StudyMonitor, training_eta
from tests_support import InkRater, ink_run_specs

ESCAPES = re.compile(r"[\r\x1b]")


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_the_display_is_bars_on_a_terminal_lines_elsewhere_and_nothing_when_quiet():
    assert display_mode(stream=Tty()) == "bar"
    assert display_mode(stream=io.StringIO()) == "lines"
    assert display_mode(quiet=True, stream=Tty()) == "quiet"
    assert duration(3725) == "1 h 02 min" and duration(125) == "2 min 05 s" and duration(None) == "?"


def test_lines_are_timestamped_and_plain():
    out = io.StringIO()
    line = stamp_line("a\rb\x1b[2Kc\nd", out, now=0.0)
    assert out.getvalue() == line + "\n" and not ESCAPES.search(out.getvalue())
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d abcd", line)
    with Phase("evaluation", 4, "lines", out) as phase:
        phase.stage("features")
        phase.advance(2)
        phase.stage("win rates")
        phase.advance(2)
    text = out.getvalue().splitlines()[1:]
    assert [t.split(" ", 2)[2].split(" (")[0] for t in text[:2]] == ["evaluation: features", "evaluation: win rates"]
    assert "50% of the phase done" in text[1] and text[2].split(" ", 2)[2].startswith("evaluation: done in")
    quiet = io.StringIO()
    with Phase("evaluation", 4, "quiet", quiet) as phase:
        phase.stage("features")
    assert quiet.getvalue() == ""


def test_late_iterations_are_counted_at_their_own_cost():
    # T=10, H=3: iterations 0-3 early, 4-9 late
    assert seconds_left(10, 3, 0, 1.0, 2.0) == 4 * 1.0 + 6 * 2.0
    assert seconds_left(10, 3, 5, 1.0, 2.0) == 5 * 2.0
    assert seconds_left(10, 3, 10, 1.0, 2.0) == 0.0
    c = Costs()
    for i in range(4):
        c.add(i, 3, 0.5)
    early, late = c.per_iteration(S=2)
    assert early == 0.5 and late == pytest.approx(0.5 * LATE_COST_PRIOR)  # no late iteration yet: the prior
    c.add(4, 3, 3.0)
    assert c.per_iteration(S=2)[1] == pytest.approx(0.5 * LATE_COST_PRIOR)  # fewer than S: not yet a measure
    c.add(5, 3, 1.0)
    assert c.per_iteration(S=2) == (0.5, 2.0)


def _job(tmp_path, k, runs=2, T=10, H=3):
    specs = tuple(RunSpec.of("Ada" if r else "", 3, r) for r in range(runs))
    return GroupJob(dir=str(tmp_path / f"group{k}"), specs=specs, hitl=HitlConfig(T=T, H=H, S=2), log="",
                    name=f"group {k + 1} of 3")


def _record(job, iteration, early=(0.0, 0), late=(0.0, 0), stage="training", when=None):
    return Record(job.name, describe_runs(list(job.specs)), job.hitl.T, job.hitl.H, job.hitl.S, len(job.specs), 0,
                  iteration, pid=1234, stage=stage, costs=Costs(early[0], early[1], late[0], late[1]),
                  time=time.time() if when is None else when)


def test_the_time_left_places_the_groups_on_the_workers(tmp_path):
    jobs = [_job(tmp_path, k) for k in range(3)]
    now = 1000.0
    # group 0 measured 4 early iterations at 1 s and 2 late at 2 s, at iteration 6; 1 and 2 not started
    records = {0: _record(jobs[0], 6, early=(4.0, 4), late=(4.0, 2), when=now), 1: None, 2: None}
    left0 = 4 * 2.0  # its own costs
    full = 2 * seconds_left(10, 3, 0, 0.5, 1.0)  # per run and iteration from group 0, times 2 runs = 16 s
    # two workers: group 1 starts now on the free worker, group 2 after group 0 (at 8 s)
    assert training_eta(jobs, records, set(), workers=2, now=now) == pytest.approx(max(full, left0 + full))
    # one worker: everything in sequence
    assert training_eta(jobs, records, set(), workers=1, now=now) == pytest.approx(left0 + 2 * full)
    # time passed since the record was written counts
    assert training_eta(jobs, records, set(), workers=1, now=now + 3) == pytest.approx(left0 - 3 + 2 * full)
    assert training_eta(jobs, {0: None, 1: None, 2: None}, set(), workers=2) is None  # nothing measured yet
    assert training_eta(jobs, records, {1, 2}, workers=2, now=now) == pytest.approx(left0)


def test_without_a_terminal_the_study_prints_a_plain_line_per_group_every_n_iterations(tmp_path):
    jobs = [_job(tmp_path, k, T=40, H=10) for k in range(2)]
    for j in jobs:
        (tmp_path / j.dir).mkdir()
    out = io.StringIO()
    monitor = StudyMonitor(jobs, workers=2, mode="lines", every=10, stream=out, poll=3600).start()
    for it in range(0, 41, 5):  # what the two workers write, read at each of their writes
        for k, j in enumerate(jobs):
            rec = _record(j, it, early=(0.1 * min(it, 11), min(it, 11)), late=(0.2 * max(it - 11, 0), max(it - 11, 0)),
                          stage="training" if it < 40 else "finished")
            rec.pid = 100 + k
            rec.marks = [{"iteration": m, "time": time.time(), "d_fake": 0.5, "alpha": 0.0}
                         for m in range(10, it + 1, 10)]
            (tmp_path / j.dir / RECORD).write_text(json.dumps({**rec.__dict__, "costs": rec.costs.__dict__}))
        monitor.update()
    monitor.close()
    text = out.getvalue()
    assert not ESCAPES.search(text)
    lines = text.splitlines()
    assert all(re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d ", ln) for ln in lines)
    g1 = [ln for ln in lines if "group 1 of 3, worker 1: iteration" in ln]
    assert [int(re.search(r"iteration (\d+)/40", ln).group(1)) for ln in g1] == [10, 20, 30, 40]  # each once
    assert "users Ada, without preference; numerals 3; seeds 0, 1" in text  # each group named by its runs
    assert any("group 2 of 3, worker 2: finished" in ln for ln in lines)
    assert "time left" in g1[0] and lines[-1].split(" ", 2)[2].startswith("study: training done in")


def test_a_record_is_read_back_as_written(tmp_path):
    specs = ink_run_specs()
    rec = ProgressRecord(tmp_path / RECORD, "group 1 of 1", specs, T=8, H=3, S=2, start=0, every=4, line_every=4)
    back = read_record(tmp_path / RECORD)
    assert back.runs == "1 runs (users ink; numerals 3; seeds 7)" and back.iteration == 0
    assert read_record(tmp_path / "missing.json") is None
    rec.stage("finished")
    assert read_record(tmp_path / RECORD).stage == "finished"


def _train(tmp_path, watchers=()):
    torch.manual_seed(0)
    cfg = HitlConfig(T=8, H=3, S=2, K=3, N=8, h_steps=2, seed=5)
    algo = Algorithm2(ink_run_specs() + [RunSpec.of("", 3, 7)], {"ink": InkRater()}, cfg)
    algo.train(on_iteration=lambda a, i: [w(a, i) for w in watchers])
    return algo


def test_curves_and_progress_record_what_training_computed_and_change_no_number(tmp_path):
    plain = _train(tmp_path)
    curves = TrainingCurves("csv", tmp_path / "curves", every=2)
    losses = []
    record = ProgressRecord(tmp_path / RECORD, "group", ink_run_specs(), T=8, H=3, S=2, start=0, every=1)
    watched = _train(tmp_path, [curves, record, lambda a, i: losses.append({k: v.clone() for k, v in
                                                                             a.last_losses.items()})])
    curves.close()
    for name, p in plain.G.state_dict().items():
        assert torch.equal(p, watched.G.state_dict()[name]), name
    assert json.dumps(plain.history) == json.dumps(watched.history)
    # one CSV per run and loss (TorchRL's CSVLogger), points every 2 iterations and at T; H at the rounds
    root = tmp_path / "curves" / "training" / "scalars"

    def read(name):
        with open(root / f"{name}.csv") as fh:
            return [(int(s), float(v)) for s, v in csv.reader(fh)]
    d = read("ink/3/loss_D")
    assert [s for s, _ in d] == [1, 3, 5, 7]
    assert [v for _, v in d] == pytest.approx([float(losses[s]["D"][0]) for s, _ in d])
    assert [s for s, _ in read("nopref/3/s7/loss_G")] == [1, 3, 5, 7]
    assert [s for s, _ in read("ink/3/loss_H")] == [4, 6]  # rounds: i > H and i mod S == 0
    assert not (root / "nopref" / "3" / "s7" / "loss_H.csv").exists()
    assert [v for _, v in read("group/alpha")] == pytest.approx([watched.history[s]["alpha"] for s in (1, 3, 5, 7)])
    rec = read_record(tmp_path / RECORD)
    assert rec.iteration == 8 and rec.costs.early_done == 3 and rec.costs.late_done == 4  # iteration 0: warm-up


def test_per_run_losses_add_up_to_the_losses_trained_on():
    from tensordict import TensorDict

    from hitl.losses import DiscriminatorLoss
    from hitl.networks import ConvCritic

    D = ConvCritic([1, 2, 3], "D")
    td = TensorDict(real=torch.rand(3, 4, 1, 28, 28), fake=torch.rand(3, 4, 1, 28, 28))
    out = DiscriminatorLoss(D)(td, generator=torch.Generator().manual_seed(0))
    assert out["loss_discriminator_per_run"].shape == (3,) and not out["loss_discriminator_per_run"].requires_grad
    assert float(out["loss_discriminator_per_run"].sum()) == pytest.approx(float(out["loss_discriminator"]), rel=1e-6)


def test_loggers_are_checked_before_any_work(monkeypatch):
    with pytest.raises(ConfigError, match="logger must be one of csv, tensorboard, none"):
        check_logger("wandb")
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else real(name, *a))
    with pytest.raises(ConfigError, match=r"needs the tensorboard package: pip install -e '\.\[tensorboard\]'"):
        check_logger("tensorboard")
    from studies.ten_users.config import StudyConfig

    with pytest.raises(ConfigError, match="tensorboard package"):
        StudyConfig(logger="tensorboard")


def test_tensorboard_curves_when_the_extra_is_installed(tmp_path):
    pytest.importorskip("tensorboard", reason="the optional extra: pip install -e '.[tensorboard]'")
    curves = TrainingCurves("tensorboard", tmp_path / "tb", every=4)
    _train(tmp_path, [curves])
    curves.close()
    events = list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0


def test_quiet_is_a_flag_and_progress_options_are_not_the_studys_identity(tmp_path):
    from studies.ten_users.cli import parse_configs, study_identity
    from studies.ten_users.config import StudyConfig
    import argparse

    from sim.config import add_dataclass_args

    ap = argparse.ArgumentParser()
    ap.add_argument("--config")
    add_dataclass_args(ap, StudyConfig)
    add_dataclass_args(ap, HitlConfig, prefix="hitl-")
    study, _ = parse_configs(ap.parse_args(["--quiet"]))
    assert study.quiet and not study.shows_progress()
    loud, _ = parse_configs(ap.parse_args(["--quiet", "false", "--progress-every", "7"]))
    assert not loud.quiet and loud.shows_progress() and loud.progress_every == 7
    assert study_identity(study, HitlConfig()) == study_identity(loud, HitlConfig())
    with pytest.raises(ConfigError, match="progress_every"):
        StudyConfig(progress_every=0)
    assert np.isfinite(LATE_COST_PRIOR)


def test_on_a_terminal_each_group_has_a_named_bar_under_the_studys_bar(tmp_path):
    jobs = [_job(tmp_path, k, T=40, H=10) for k in range(2)]
    (tmp_path / jobs[0].dir).mkdir()
    rec = _record(jobs[0], 20, early=(1.0, 10), late=(2.0, 9))
    (tmp_path / jobs[0].dir / RECORD).write_text(json.dumps({**rec.__dict__, "costs": rec.costs.__dict__}))
    out = Tty()
    monitor = StudyMonitor(jobs, workers=2, mode="bar", stream=out, poll=3600).start()
    monitor.update()
    screen = out.getvalue()
    monitor.close()
    assert "study: training 2 groups on 2 workers" in screen and "20/80" in screen and "time left" in screen
    assert "group 1 of 3, worker 1: 2 runs (users Ada, without preference" in screen and "20/40" in screen
    assert "group 2 of 3: 2 runs" in screen  # not started: no worker yet


def test_the_learner_alone_names_its_runs_in_plain_lines_without_a_terminal(capsys):
    from hitl.train import PROGRESS_EVERY

    cfg = HitlConfig(T=PROGRESS_EVERY, H=PROGRESS_EVERY - 2, S=2, K=3, N=8, h_steps=1, seed=5)
    Algorithm2(ink_run_specs(), {"ink": InkRater()}, cfg, progress=True).train()
    err = capsys.readouterr().err
    assert not ESCAPES.search(err)
    (line,) = err.splitlines()
    assert re.fullmatch(rf"\d{{4}}-\d\d-\d\d \d\d:\d\d:\d\d Algorithm 2, 1 runs \(users ink; numerals 3; seeds 7\): "
                        rf"iteration {PROGRESS_EVERY}/{PROGRESS_EVERY}, D\(fake\) \d\.\d\d, alpha \d\.\d\d", line)


def test_the_late_cost_comes_from_the_cost_book_of_the_same_settings(tmp_path):
    """A finished group keeps its measured late/early ratio under its settings; the next group of
    those settings estimates its late iterations from it (not from the guess) until it measures
    its own, and the study's line says which of the three the time left rests on."""
    from hitl.progress import GUESS, MEASURED, RECORDED, CostBook, cost_key

    book = CostBook(tmp_path / "costs.json")
    key = cost_key(2, {**HitlConfig().identity(), "h_model": "cnn"})
    assert key == cost_key(2, {**HitlConfig(T=50, H=20, seed=3).identity(), "h_model": "cnn"})  # T, H, seed: no
    assert key != cost_key(4, {**HitlConfig().identity(), "h_model": "cnn"})  # the group's size: yes
    assert book.ratio(key) is None
    specs = ink_run_specs()
    first = ProgressRecord(tmp_path / "a.json", "group", specs, T=8, H=3, S=2, start=0, book=book, key=key)
    assert first.record.costs.late_source(2) == GUESS and first.record.costs.ratio == LATE_COST_PRIOR
    for i, s in enumerate([1.0] * 4 + [3.0] * 4):  # measured: early 1 s, late 3 s
        first.record.costs.add(i, 3, s)
    assert first.record.costs.late_source(2) == MEASURED
    first.stage("sampling")  # trained: the ratio goes into the book
    assert book.ratio(key) == pytest.approx(3.0)
    second = ProgressRecord(tmp_path / "b.json", "group", specs, T=8, H=3, S=2, start=0, book=book, key=key)
    second.record.costs.add(0, 3, 0.5)
    assert second.record.costs.late_source(2) == RECORDED and second.record.costs.per_iteration(2) == (0.5, 1.5)
    (tmp_path / "costs.json").write_text("not json")  # an unreadable book informs nothing, and breaks nothing
    assert CostBook(tmp_path / "costs.json").ratio(key) is None


def test_the_time_left_says_when_it_is_a_guess(tmp_path):
    jobs = [_job(tmp_path, k, T=40, H=10) for k in range(1)]
    monitor = StudyMonitor(jobs, workers=1, mode="quiet")
    monitor.records = {0: _record(jobs[0], 8, early=(0.8, 8))}  # before H: the late cost is the prior
    assert "a guess" in monitor.eta_text()
    monitor.records = {0: _record(jobs[0], 20, early=(1.0, 10), late=(4.0, 9))}  # one round measured
    assert "a guess" not in monitor.eta_text() and "time left" in monitor.eta_text()
    rec = _record(jobs[0], 8, early=(0.8, 8))
    rec.costs.ratio_source = "as recorded for these settings"
    monitor.records = {0: rec}
    assert "a guess" not in monitor.eta_text()
    assert "(as recorded for these settings)" in StudyMonitor._cost_text(rec)


def test_a_rising_late_cost_is_read_from_the_recent_rounds():
    from hitl.progress import RECENT

    c = Costs()
    c.add(0, 0, 1.0)
    for i in range(1, 201):  # late iterations cost 1 s each at first, 3 s each from the 100th on
        c.add(i, 0, 1.0 if i <= 100 else 3.0)
    early, late = c.per_iteration(S=10)
    assert early == 1.0 and late == pytest.approx(3.0)  # the mean over all late ones would be 2.0
    assert len(c.recent_late) == RECENT

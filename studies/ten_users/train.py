"""Training the study's groups: one group in one process (:func:`train_group`), and all the groups
fanned out over worker processes, Ray tasks, or this process (:func:`run_training`)."""
from __future__ import annotations

import io
import json
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from hitl.curves import TrainingCurves
from hitl.preference import PreferenceModelFactory
from hitl.progress import RECORD, CostBook, ProgressRecord, cost_key
from hitl.runs import RunSpec
from sim.config import ConfigError
from sim.files import private_dir, write_atomic
from sim.plugins import is_plugin, load_plugin
from studies.ten_users.config import H_MODELS, StudyConfig
from studies.ten_users.cost import peak_rss_bytes
from studies.ten_users.plan import RESULT, GroupJob

HELD_OUT = 400  # held-out writing per run for H's accuracy (its own stream of the evaluation seed)


def true_utility_reward(specs: list[RunSpec], panel: dict):
    """The upper-bound ablation's r^HP: each preference run's images scored by its oracle
    user's true utility (what a perfect H would learn), ``[P, n]``."""
    pref = [s for s in specs if s.preference]
    missing = sorted({s.user for s in pref if not hasattr(panel.get(s.user), "utility")})
    if missing:
        raise ConfigError(f"reward 'oracle' needs oracle users; no utility for: {', '.join(missing)}")

    def reward(images):
        import torch

        return torch.stack([torch.as_tensor(panel[s.user].utility(images[p].numpy(), s.numeral), dtype=torch.float32)
                            for p, s in enumerate(pref)])
    return reward


def preference_model(h_model: str, ensemble: int) -> PreferenceModelFactory | None:
    """The factory Algorithm 2 builds H with (``None``: the paper's CNN).  ``descriptors``: a
    Bradley-Terry model linear in ``[f, f^2]`` of the style descriptors ``f`` (z units of the
    numeral's MNIST digits), the realizable case where H reads what the oracles measure but
    must learn from the answers which way and how much each user cares.  ``MODULE:FACTORY`` (or
    ``FILE.py:FACTORY``): a factory from outside the package, ``factory(seeds, specs) ->
    PreferenceModel`` (``hitl.preference``), called as Algorithm 2 calls its own."""
    if h_model == "cnn":
        return None
    if is_plugin(h_model):
        return load_plugin(h_model, "preference model factory")
    if h_model != "descriptors":
        raise ConfigError(f"h_model must be one of {', '.join(H_MODELS)}; got {h_model!r}")
    from hitl.preference import DescriptorPreferenceLearner
    from oracles.style import descriptors

    def make(seeds, specs):
        return DescriptorPreferenceLearner(seeds, [s.numeral for s in specs], descriptors, ensemble)
    return make


def held_out_accuracy(algo, specs: list[RunSpec], panel: dict, held) -> tuple[dict[str, float], dict[str, float]]:
    """H's agreement with its oracle's true utility on pairs of held-out writing of its own
    generator (consecutive samples paired), per preference run whose user is an oracle: on every
    pair whose utilities differ, and (``decided_agreement``) on the pairs the oracle decides."""
    tests = []  # per preference run: its decisive pairs, scored by the stacked H in one call
    for r in algo.pref_idx:
        spec = specs[r]
        user = panel.get(spec.user)
        if user is None:
            tests.append(None)
            continue
        x = held[r].numpy()
        u = user.utility(x, spec.numeral)
        a, b = np.arange(0, len(x), 2), np.arange(1, len(x), 2)
        decisive = u[a] != u[b]
        tests.append((x[a][decisive], x[b][decisive], (u[a] > u[b])[decisive]) if decisive.any() else None)
    any_gap = {specs[r].run: acc for r, acc in zip(algo.pref_idx, algo.pref.accuracies(tests)) if acc is not None}
    return any_gap, decided_agreement(algo, specs, panel, [held[r] for r in algo.pref_idx])


def human_writing_accuracy(algo, specs: list[RunSpec], panel: dict, n: int) -> dict[str, float]:
    """H's agreement with its oracle's true utility on the pairs the oracle decides among ``n``
    human digits of the run's numeral (the data set D learns from; H never trains on them, and
    no generator was optimised against H on them): what H learned of its user, apart from
    where its own generator's optimisation took the writing."""
    return decided_agreement(algo, specs, panel, [algo.real[r][:n] for r in algo.pref_idx])


def decided_agreement(algo, specs: list[RunSpec], panel: dict, images: list) -> dict[str, float]:
    """Per preference run ``p`` whose user is an oracle, H's agreement with the oracle's true
    utility on the consecutive pairs of ``images[p] [n_p, 1, 28, 28]`` that the oracle decides
    (``|u_left - u_right| > both_threshold``: it would answer Left or Right; the pairs
    ``studies.preference_bench`` scores agreement on), H preferring the left image where its
    score is higher (as ``accuracy`` reads it).  Every run's images are scored in one call of the
    stacked H (the first ``min n_p`` of each)."""
    import torch

    n = min(len(x) for x in images) if images else 0
    if n < 2:
        return {}
    scores = algo.pref.scores(torch.stack([torch.as_tensor(np.asarray(x[:n], np.float32)) for x in images])).numpy()
    a, b = np.arange(0, n - 1, 2), np.arange(1, n, 2)
    out = {}
    for p, r in enumerate(algo.pref_idx):
        user = panel.get(specs[r].user)
        if user is None:
            continue
        u = user.utility(np.asarray(images[p][:n], np.float32), specs[r].numeral)
        keep = np.abs(u[a] - u[b]) > user.both_threshold
        if keep.any():
            out[specs[r].run] = float(((scores[p, a] > scores[p, b]) == (u[a] > u[b]))[keep].mean())
    return out


def train_group(job: GroupJob) -> str:
    """Train one group of runs and write its evaluation artefacts; returns the group folder."""
    import torch

    torch.set_num_threads(1)
    from hitl.log import ComparisonLog
    from hitl.terminal import SessionQuit, TerminalSource
    from hitl.train import Algorithm2
    from oracles import load_panel

    gdir = Path(job.dir)
    done = gdir / RESULT
    if done.exists():
        return str(gdir)
    t0, c0 = time.time(), time.process_time()
    private_dir(gdir)
    specs, cfg = list(job.specs), job.hitl
    panel = {u.name: u for u in load_panel(job.panel or None)}
    sources = dict(panel)
    for name in job.human:  # a person at this terminal instead of the oracle
        sources[name] = TerminalSource(name)
    log = ComparisonLog(job.log, settings=json.loads(job.log_settings))
    try:
        log.check_runs(job.runs)  # no answer of these runs was given under other settings
        users = {u: sources[u] for u in {s.user for s in specs if s.preference}}
        bar = False  # the study's process shows the progress, from the group's record (hitl.progress)
        reward_model = true_utility_reward(specs, panel) if job.reward == "oracle" else None
        h_factory = preference_model(job.h_model, cfg.ensemble)
        if job.arm_workers and job.ray:  # arm workers anywhere in the Ray cluster feed this learner
            from hitl.distributed import RayArmAlgorithm2

            algo = RayArmAlgorithm2(specs, users, cfg, log=log, out_dir=gdir, progress=bar, address=job.ray,
                                    num_workers=job.arm_workers, reward_model=reward_model,
                                    preference_model=h_factory)
        elif job.arm_workers:  # arm worker processes of this machine feed this learner
            from hitl.distributed import LocalArmAlgorithm2

            algo = LocalArmAlgorithm2(specs, users, cfg, log=log, out_dir=gdir, progress=bar,
                                      num_workers=job.arm_workers, reward_model=reward_model,
                                      preference_model=h_factory)
        else:
            algo = Algorithm2(specs, users, cfg, log=log, out_dir=gdir, progress=bar, reward_model=reward_model,
                              preference_model=h_factory)
        watchers = []  # what watches the training: they read it and change no number
        record = None
        if job.progress:
            settings = {**cfg.identity(), "reward": job.reward, "h_model": job.h_model, "arm_workers": job.arm_workers}
            record = ProgressRecord(gdir / RECORD, job.name, specs, cfg.T, cfg.H, cfg.S, algo.iteration,
                                    line_every=job.progress_every, book=CostBook(),
                                    key=cost_key(len(specs), settings))
            watchers.append(record)
        training_curves = TrainingCurves(job.logger, gdir / "curves", job.log_every)
        watchers.append(training_curves)
        try:
            algo.train(on_iteration=lambda a, i: [w(a, i) for w in watchers])
        except SessionQuit as quit_:  # a person stopped: every answer is in the study's log
            raise quit_.kept_in(job.log) from None
        finally:
            training_curves.close()
        if record is not None:
            record.stage("sampling")
        images, _ = algo.sample(job.samples, seed=job.seed)
        held, _ = algo.sample(HELD_OUT, seed=job.seed, stream="held out")
        h_acc, h_decided = held_out_accuracy(algo, specs, panel, held) if algo.pref is not None else ({}, {})
        h_human = human_writing_accuracy(algo, specs, panel, HELD_OUT) if algo.pref is not None else {}
        buffer = io.BytesIO()
        np.savez_compressed(buffer, images=np.round(images.numpy()[:, :, 0] * 255).astype(np.uint8))
        write_atomic(gdir / "result.npz", buffer.getvalue())
        curves = {
            "d_real": [h["d_real"] for h in algo.history], "d_fake": [h["d_fake"] for h in algo.history],
            "h_accuracy": [(h["iteration"], h["h_accuracy"]) for h in algo.history if "h_accuracy" in h],
        }
        result = {"runs": job.runs, "h_accuracy": h_acc, "h_accuracy_decided": h_decided,
                  "h_accuracy_human": h_human, "curves": curves,
                  "answers": {s.run: log.count(s.run) for s in specs if s.preference}, "seconds": time.time() - t0,
                  "cpu_seconds": time.process_time() - c0, "cpu_seconds_by_part": cpu_by_part(algo),
                  "peak_rss_bytes": peak_rss_bytes()}
        write_atomic(done, json.dumps(result).encode())  # last: a group with its result.json is finished
        if record is not None:
            record.stage("finished")
        algo.close()
    finally:
        log.close()
    return str(gdir)


def cpu_by_part(algo) -> dict[str, float]:
    """CPU seconds of the group's training by part of Algorithm 2 (and of its preference rounds)."""
    parts = dict(algo.clock.snapshot())
    if algo.preference_round is not None:
        parts.update({f"preference: {k}": v for k, v in algo.preference_round.clock.snapshot().items()})
    return parts


def die_with_parent(parent: int) -> None:
    """A worker process's initializer: the worker dies when the study's process dies, however it
    dies (SIGKILL included), so no orphan trains on or writes the log.  On Linux the kernel
    kills it (``prctl(PR_SET_PDEATHSIG, SIGKILL)``); elsewhere a thread watches the parent."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # 1: PR_SET_PDEATHSIG
    else:  # pragma: no cover - not Linux
        def watch():
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)
        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent:  # the parent died before the line above took effect
        os._exit(1)


def in_this_process(study: StudyConfig, jobs: list) -> bool:
    """Whether the groups train here, one after another (a person at the terminal, Ray arm
    workers, one worker or one group)."""
    return bool(study.arm_workers or study.human_list() or (not study.ray and (len(jobs) == 1 or study.workers == 1)))


def concurrent_groups(study: StudyConfig, jobs: list) -> int:
    """How many of ``jobs`` (groups, planned or not) train at once (as :func:`run_training` runs them)."""
    if in_this_process(study, jobs):
        return 1
    return len(jobs) if study.ray else min(len(jobs), study.workers)


def check_checkpoints(jobs: list[GroupJob]) -> None:
    """Every untrained group's checkpoint, read before any group trains: one that is not a
    checkpoint, or of other settings, is refused in one line before the others spend their time."""
    from hitl.train import checkpoint_identity, read_checkpoint

    for job in jobs:
        path = Path(job.dir) / "checkpoint.pt"
        if path.exists() and not (Path(job.dir) / RESULT).exists():
            read_checkpoint(path, checkpoint_identity(job.hitl, job.specs))


def run_training(study: StudyConfig, jobs: list[GroupJob]) -> list[Path]:
    """Train every group: in this process (a person at the terminal, Ray arm workers, one
    worker), as Ray tasks (``--ray``), or in ``workers`` spawned processes that die with this one."""
    if in_this_process(study, jobs):
        # the learners run here, one group after another (a person answers at this terminal;
        # or the arms run on Ray)
        return [Path(train_group(j)) for j in jobs]
    if study.ray:
        from studies.scale_out import run_jobs_on_ray

        return [Path(p) for p in run_jobs_on_ray(train_group, jobs, study.ray)]
    with ProcessPoolExecutor(min(len(jobs), study.workers), mp_context=get_context("spawn"),
                             initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        return [Path(p) for p in pool.map(train_group, jobs)]

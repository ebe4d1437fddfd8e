"""The study's plan: its runs (users x numerals x seeds, plus the discriminator-only runs), their
training groups, and one typed :class:`GroupJob` per group for the process that trains it."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hitl.config import HitlConfig
from hitl.runs import RunSpec
from studies.ten_users.config import StudyConfig

LOG = "comparisons.sqlite"  # every answer of the study, in its output folder
RESULT = "result.json"  # a group folder's results, written last: a group with it is finished
LOCK = ".lock"  # held by the study running in the output folder (sim.files.Lock)


def plan_runs(study: StudyConfig, users: list[str]) -> list[RunSpec]:
    """Seed-major, then numeral: the discriminator-only run, then each user's."""
    runs = []
    for s in study.seed_list():
        for n in study.numeral_list():
            runs.append(RunSpec.of("", n, s))
            runs += [RunSpec.of(u, n, s) for u in users]
    return runs


def split_groups(runs: list[RunSpec], k: int) -> list[list[RunSpec]]:
    """Round-robin into k groups (balanced work per process); deterministic."""
    groups = [runs[i::k] for i in range(k)]
    return [g for g in groups if g]


@dataclass(frozen=True)
class GroupJob:
    """What one training process needs to train one group of runs and evaluate its writing
    (picklable: it crosses to spawned workers and Ray tasks)."""

    dir: str  # the group's folder: checkpoint, result.json / result.npz
    specs: tuple[RunSpec, ...]
    hitl: HitlConfig
    log: str  # the study's comparison log
    panel: str = ""  # panel file ("" = the default panel)
    samples: int = 500  # final samples per run
    seed: int = 0  # evaluation sampling
    progress: bool = False  # keep the group's progress record (hitl.progress) for the study's display
    progress_every: int = 50  # the display's line interval: the record is written at its multiples too
    name: str = "group 1 of 1"  # the group, in the study's progress and curves
    logger: str = "csv"  # the training curves' TorchRL logger (hitl.curves): csv, tensorboard or none
    log_every: int = 10  # iterations between the curves' D and G points
    human: tuple[str, ...] = ()  # users answered by a person at this terminal
    arm_workers: int = 0  # arm worker processes feeding the learner (0: in-process collection)
    ray: str = ""  # the Ray address (with arm_workers: Ray workers; without: MultiSyncCollector workers)
    reward: str = "learned"
    h_model: str = "cnn"
    log_settings: str = "{}"  # the study's settings as JSON: bound to every answer in the log (hitl.log)

    @property
    def runs(self) -> list[str]:
        return [s.run for s in self.specs]


def plan_jobs(study: StudyConfig, cfg: HitlConfig, runs: list[RunSpec], out: Path,
              log_settings: str = "{}") -> list[GroupJob]:
    groups = split_groups(runs, study.groups)
    return [GroupJob(dir=str(out / "work" / f"group{k}"), specs=tuple(g), hitl=cfg, log=str(out / LOG),
                     panel=study.panel, samples=study.samples, seed=study.seed, progress=study.shows_progress(),
                     progress_every=study.progress_every, name=f"group {k + 1} of {len(groups)}",
                     human=tuple(study.human_list()), arm_workers=study.arm_workers, ray=study.ray,
                     reward=study.reward, h_model=study.h_model, log_settings=log_settings, logger=study.logger,
                     log_every=study.log_every)
            for k, g in enumerate(groups)]

"""What the two strokes studies' configurations share, and how a configuration is read.

:class:`StrokeStudyConfig` holds the settings both studies have (the stroke types, the batch,
the schedule of g- and d-steps, the real strokes and the evaluation, the writer, the seeds); each
study's config adds its paper's sizes, learning rates, epochs and output folder.  Values come
from the dataclass's defaults < a config file (its ``[section]`` table, or its top level) < the
command line (:func:`load_config`, through :mod:`sim.config`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from hitl.strokes.adversarial import BASELINES
from sim.config import ConfigError, load_file, resolve
from sim.strokes.types import StrokeTypeError, resolve_types
from sim.writers import WRITERS


@dataclass
class StrokeStudyConfig:
    """The settings of a strokes study that do not depend on the paper."""

    types: str = "all"  # comma-separated stroke types, or "all"
    N: int = 64  # strokes per g-step; fakes per d-step equal the real ones
    baseline: str = "normalised"  # "none" is the papers' policy gradient as printed
    g_steps: int = 1  # per epoch (Algorithm 1)
    d_steps: int = 1
    per_type: int = 800  # real strokes per type (paper 001: "more than 500"); 3/4 train, 1/4 held out
    n_eval: int = 200  # strokes written per checkpoint for FID/KID/accuracy (= held-out per type)
    checkpoints: int = 8  # evaluations after the start, evenly spaced
    writer: str = "fast"  # "fast" or "arm"
    data_seed: int = 0  # which KanjiVG strokes, their split and the judge: fixed across learner seeds
    judge_seed: int = 202  # the stroke-type classifier (FID features), never the discriminator
    seed: int = 0
    threads: int = 1
    progress: bool = True

    def __post_init__(self):
        try:
            self.type_list = resolve_types(self.types)
        except StrokeTypeError as exc:
            raise ConfigError(str(exc)) from None
        if self.baseline not in BASELINES:
            raise ConfigError(f"baseline must be one of {', '.join(BASELINES)}; got {self.baseline!r}")
        if self.writer not in WRITERS:
            raise ConfigError(f"writer must be one of {', '.join(WRITERS)}; got {self.writer!r}")
        self.check_positive("N", "g_steps", "d_steps", "per_type", "checkpoints", "threads")

    def check_positive(self, *names: str) -> None:
        for name in names:
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1; got {getattr(self, name)}")

    def epochs_for(self, name: str) -> int:
        """Epochs of the stroke type ``name`` (a study's config decides)."""
        raise NotImplementedError

    def settings(self) -> dict:
        """What the results depend on (``config.json``, ``findings.json``)."""
        return {k: v for k, v in asdict(self).items() if k not in ("progress", "out")}


def load_config(cls, args, section: str):
    """Defaults < config file (its ``[section]`` table if it has one, else its top level) < command line."""
    path = getattr(args, "config", None)
    tabled = bool(path) and isinstance(load_file(path).get(section), dict)
    return resolve(cls, args, section if tabled else None)

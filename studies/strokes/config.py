"""What the two strokes studies' configurations share, and how a configuration is read.

:class:`StrokeStudyConfig` holds the settings both studies have (the stroke types, the batch,
the schedule of g- and d-steps, the real strokes and the evaluation, the writer, the seeds); each
study's config adds its paper's sizes, learning rates, epochs and output folder.  Values come
from the dataclass's defaults < a config file (its ``[section]`` table, or its top level) < the
command line (:func:`load_config`, through :mod:`sim.config`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

from hitl.strokes.adversarial import BASELINES, IMITATION_SCHEDULES, AdversarialHyper
from sim.config import ConfigError, given_values, load_file, option_name, resolve
from sim.seeding import seed_error
from sim.strokes.types import STROKE_NAMES, StrokeTypeError, resolve_types, stroke_type
from sim.writers import WRITERS
from studies.strokes.bench import SELECTION_REFERENCES
from studies.strokes.training import SELECTIONS

# the fields of hitl.strokes.adversarial.AdversarialHyper a study config sets under the same name
LEVERS = ("minibatch_kernels", "minibatch_dims", "diversity", "diversity_k", "direction", "ema", "imitation_weight",
          "imitation_samples", "imitation_pool", "imitation_reverse", "kl_to_start")


@dataclass
class StrokeStudyConfig:
    """The settings of a strokes study that do not depend on the paper.

    Model selection on the validation split over G and its moving average is on by default
    (both studies measured better with it); the levers against mode collapse and the start
    reward are off here, and each study's config turns on those its measurements support (the
    ablation tables in results/ablations/); ``paper = True`` sets :attr:`PAPER`, the papers' algorithm,
    whatever the other settings say."""

    types: str = "paper"  # comma-separated stroke types, "paper" (the study's paper's set) or "all"
    N: int = 64  # strokes per g-step; fakes per d-step equal the real ones
    baseline: str = "normalised"  # "none" is the papers' policy gradient as printed
    g_steps: int = 1  # per epoch (Algorithm 1)
    d_steps: int = 1  # d-steps per epoch (Algorithm 1)
    minibatch_kernels: int = 0  # minibatch discrimination in D (Salimans et al. 2016); 0 = the papers' D
    minibatch_dims: int = 5  # dimensions of each minibatch-discrimination kernel
    diversity: float = 0.0  # weight of the kNN entropy reward (the numeral learner's); 0 = D's reward only
    diversity_k: int = 3  # the entropy reward's k-th nearest neighbour within the batch
    direction: float = 0.0  # weight of the start reward (brush lands where people start); 0 = D's only
    ema: float = 0.99  # decay of the moving average of G's weights (EMA, evaluated beside G); 0 = none
    imitation: int = 0  # steps of behaviour cloning on the training strokes before Algorithm 1; 0 = the papers
    imitation_types: str = ""  # "type:steps,...": where a type's cloning steps differ from imitation (measured); "" =
    #                            none
    imitation_lr: float = 1e-3  # its Adam learning rate
    imitation_schedule: str = "constant"  # the learning rate over the cloning steps: "constant" or "cosine" (to 0)
    imitation_weight: float = 0.0  # the demonstrations' likelihood kept in every g-step's loss; 0 = REINFORCE only
    imitation_samples: int = 1  # noise draws per demonstration, the best counts (best of many); 1 = plain MLE
    imitation_pool: int = 0  # noise draws shared by a batch's demonstrations, each its best (the GAN); 0 =
    #                          imitation_samples
    imitation_reverse: float = 0.0  # with a pool: each of a batch of its draws also fits its best demonstration; 0 =
    #                                 none
    kl_to_start: float = 0.0  # KL(G || the cloned G) in every g-step's loss (KL control); 0 = none
    d_pretrain: int = 0  # d-steps on the (cloned) G's strokes before Algorithm 1 (SeqGAN's pre-training of D); 0 = none
    select: str = "validation"  # which generator is kept: "validation" (lowest validation FID) or "final"
    select_variety: float = 0.7  # ... among those at least this varied on the validation split (0: FID alone)
    val_draws: int = 1  # sets of validation strokes each candidate writes; selection reads their mean FID and variety
    select_reference: str = "validation"  # real strokes selection compares against: "validation" or "train+validation"
    val_strokes: int = 0  # strokes each candidate writes per set for selection; 0 = as many as the validation split
    temperatures: str = "1"  # sampling temperatures selection may pick, comma-separated; "1" = the policy as trained
    per_type: int = 800  # real strokes per type (paper 001: "more than 500"): 500 train, 100 validation, 200 held out
    n_eval: int = 200  # strokes written per checkpoint for FID/KID/accuracy (= held-out per type)
    kept_draws: int = 10  # sets of n_eval strokes the kept generator writes after training: the mean of their FIDs
    #                       (ours)
    evaluate_all: bool = False  # held-out scores for every candidate (the oracle over candidates, for analyses);
    #                     false: for those at temperature 1 (the curves), at the start and the stages,
    #                     and for the kept one (the same numbers)
    checkpoints: int = 20  # evaluations after the start, evenly spaced (the candidates of model selection)
    writer: str = "fast"  # "fast" or "arm"
    data_seed: int = 0  # which KanjiVG strokes, their split and the judge: fixed across learner seeds
    judge_seed: int = 202  # the stroke-type classifier (FID features), never the discriminator
    seed: int = 0  # the learner's seed: G, D, their noise and the written strokes
    threads: int = 1  # torch threads of each process
    workers: int = 2  # processes training the stroke types at once (does not change the numbers)
    progress: bool = True  # progress on stderr (bars on a terminal, timestamped lines elsewhere)

    paper: bool = False  # the papers' algorithm: every lever of ours off (overrides the settings above)

    PAPER_TYPES: ClassVar[tuple[str, ...]] = ()  # the study's paper's stroke types (each study sets them)
    OPTION_GROUPS: ClassVar[dict[str, tuple[str, ...]]] = {
        "data and judge": ("per_type", "n_eval", "data_seed", "judge_seed", "writer"),
        "model selection and measures": ("select", "select_variety", "val_draws", "select_reference", "val_strokes",
                                         "temperatures", "kept_draws", "evaluate_all", "checkpoints"),
        "display, progress and scale-out (none of them changes a number)": ("progress", "workers"),
    }
    # what ``paper`` sets (a study may add to it)
    PAPER: ClassVar[dict] = {"baseline": "none", "minibatch_kernels": 0, "diversity": 0.0, "direction": 0.0,
                             "ema": 0.0, "select": "final", "temperatures": "1",
                             "select_reference": "validation", "val_strokes": 0, "imitation": 0, "imitation_types": "",
                             "imitation_schedule": "constant",
                             "imitation_weight": 0.0, "imitation_pool": 0, "imitation_reverse": 0.0, "d_pretrain": 0,
                             "kl_to_start": 0.0}

    def __post_init__(self):
        for what in ("seed", "data_seed", "judge_seed"):
            why = seed_error(getattr(self, what), what)
            if why:
                raise ConfigError(why)
        if self.paper:
            for k, v in self.PAPER.items():
                setattr(self, k, v)
        try:
            paper = self.types.strip().lower() == "paper"
            self.type_list = resolve_types(self.PAPER_TYPES if paper else self.types)
        except StrokeTypeError as exc:
            raise ConfigError(str(exc)) from None
        if self.select not in SELECTIONS:
            raise ConfigError(f"select must be one of {', '.join(SELECTIONS)}; got {self.select!r}")
        if self.select_reference not in SELECTION_REFERENCES:
            raise ConfigError(f"select_reference must be one of {', '.join(SELECTION_REFERENCES)}; "
                              f"got {self.select_reference!r}")
        if (self.val_strokes < 0 or self.val_strokes == 1
                or (self.val_strokes and self.select_reference == "validation")):
            raise ConfigError(f"val_strokes must be 0 (as many as the validation split) or >= 2, and 0 with "
                              f"select_reference validation (its FID compares equal counts); got {self.val_strokes} "
                              f"with {self.select_reference}")
        if self.baseline not in BASELINES:
            raise ConfigError(f"baseline must be one of {', '.join(BASELINES)}; got {self.baseline!r}")
        try:
            AdversarialHyper(**self.levers())
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.temperature_list = parse_temperatures(self.temperatures)
        if self.writer not in WRITERS:
            raise ConfigError(f"writer must be one of {', '.join(WRITERS)}; got {self.writer!r}")
        if self.d_pretrain < 0:
            raise ConfigError(f"d_pretrain must be >= 0 (d-steps before Algorithm 1); got {self.d_pretrain}")
        if self.kl_to_start and not self.imitation:
            raise ConfigError(f"kl_to_start holds G near the G cloned from the training strokes, and imitation 0 "
                              f"clones none: set kl_to_start 0 too (got kl_to_start {self.kl_to_start:g})")
        if self.imitation < 0 or not self.imitation_lr > 0:
            raise ConfigError(f"imitation must be >= 0 and imitation_lr > 0; got {self.imitation}, {self.imitation_lr}")
        self.imitation_map = parse_per_type(self.imitation_types, "imitation_types")
        if self.imitation_schedule not in IMITATION_SCHEDULES:
            raise ConfigError(f"imitation_schedule must be one of {', '.join(IMITATION_SCHEDULES)}; "
                              f"got {self.imitation_schedule!r}")
        self.check_positive("N", "g_steps", "d_steps", "per_type", "checkpoints", "threads", "workers", "val_draws",
                            "kept_draws")

    def check_hyper(self) -> None:
        """The learner's own checks (its hyper-parameters' ``__post_init__``, through the study's
        ``hyper()``) as a :class:`ConfigError`, before any work."""
        try:
            self.hyper()
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def check_positive(self, *names: str) -> None:
        for name in names:
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1; got {getattr(self, name)}")

    def levers(self) -> dict:
        """The :class:`~hitl.strokes.adversarial.AdversarialHyper` settings this config holds."""
        return {k: getattr(self, k) for k in LEVERS} | {"batch": self.N, "baseline": self.baseline}

    def imitation_for(self, name: str) -> int:
        """Behaviour cloning steps of the stroke type ``name``: ``imitation``, unless
        ``imitation_types`` names the type; none for any type with ``imitation`` 0 (the papers')."""
        return self.imitation_map.get(name, self.imitation) if self.imitation else 0

    def epochs_for(self, name: str) -> int:
        """Epochs of the stroke type ``name`` (a study's config decides)."""
        raise NotImplementedError

    def settings(self) -> dict:
        """What the results depend on (``config.json``, ``findings.json``)."""
        return {k: v for k, v in asdict(self).items() if k not in ("progress", "out")}


def parse_temperatures(text) -> tuple[float, ...]:
    """``"1,0.7,0.5"`` -> ``(1.0, 0.7, 0.5)``: the sampling temperatures model selection may pick
    (the truncation trick of GANs, Brock et al. 2019: a generator sampled with less of its noise
    trades variety for fidelity; the variety floor on selection keeps the trade honest).  1, the
    policy as trained, must be among them (the curves, the last epoch's and the papers' choice
    are at 1); each >= 0 (0: the mode of every softmax, or the LSTM's means)."""
    try:
        temps = tuple(float(x) for x in str(text).split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"temperatures must be comma-separated numbers, e.g. '1,0.7,0.5'; got {text!r}") from None
    if not temps or 1.0 not in temps or any(not 0 <= t < float("inf") for t in temps) or len(set(temps)) != len(temps):
        raise ConfigError(f"temperatures must be distinct numbers >= 0 that include 1 (the policy as trained); "
                          f"got {text!r}")
    return temps


def parse_per_type(spec: str, what: str, every: bool = False) -> dict[str, int]:
    """``"name:k,name:k"`` -> an integer ``what`` (loops, points) per stroke type, each >= 1;
    ``every``: each of the seven types must be given (else the spec names only exceptions)."""
    out = {}
    for part in [p for p in str(spec).split(",") if p.strip()]:
        if ":" not in part:
            raise ConfigError(f"{what} entry {part!r} must look like 'stroke_type:k'")
        name, k = part.rsplit(":", 1)
        try:
            kind = stroke_type(name)
        except StrokeTypeError as exc:
            raise ConfigError(str(exc)) from None
        try:
            out[kind.name] = int(k)
        except ValueError:
            raise ConfigError(f"{what} for {kind.name} must be an integer; got {k!r}") from None
        if out[kind.name] < 1:
            raise ConfigError(f"{what} for {kind.name} must be >= 1; got {k}")
    missing = [n for n in STROKE_NAMES if n not in out]
    if every and missing:
        raise ConfigError(f"{what} spec lacks {', '.join(missing)}")
    return out


def load_config(cls, args, section: str):
    """Defaults < config file (its ``[section]`` table if it has one, else its top level) < command line."""
    path = getattr(args, "config", None)
    tabled = bool(path) and isinstance(load_file(path).get(section), dict)
    cfg = resolve(cls, args, section if tabled else None)
    if cfg.paper:  # the paper's algorithm and a lever of ours set beside it: say so, do not overwrite it
        given = given_values(cls, args, section if tabled else None)
        clash = [f"{option_name(k)} {v}" for k, v in given.items() if k in cls.PAPER and v != cls.PAPER[k]]
        if clash:
            raise ConfigError(f"--paper true runs the papers' algorithm, which {', '.join(clash)} contradicts: "
                              "drop --paper to keep the lever, or the lever to run the paper")
    return cfg


def per_type_exceptions(types, value_for, default) -> list[str]:
    """``["the long_left_falling 2000", ...]``: each of ``types`` whose ``value_for(name)`` (its
    own points, cloning steps, ...) differs from the study-wide ``default``, for a report's words."""
    return [f"the {n} {value_for(n)}" for n in types if value_for(n) != default]

"""The ten-user study's options (:class:`StudyConfig`) and the learner's settings they imply."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

from hitl.config import HitlConfig
from hitl.curves import check_logger
from hitl.feedback import check_user_name
from sim.config import ConfigError
from sim.plugins import is_plugin, load_plugin
from sim.seeding import seed_error
from sim.writers import WRITERS

H_MODELS = ("cnn", "descriptors")
REWARDS = ("learned", "oracle")


def _int_list(value, what: str) -> list[int]:
    try:
        out = [int(x) for x in str(value).replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated integers; got {value!r}") from None
    if not out or len(set(out)) != len(out):
        raise ConfigError(f"{what} must be distinct integers; got {value!r}")
    return out


@dataclass
class StudyConfig:
    OPTION_GROUPS: ClassVar[dict[str, tuple[str, ...]]] = {
        "display and progress (none of them changes a number)": (
            "progress", "quiet", "progress_every", "logger", "log_every"),
        "scale-out (none of them changes a number)": ("workers", "ray", "arm_workers"),
    }

    panel: str = ""  # panel file (TOML/JSON); "" = the default ten users
    users: str = ""  # comma-separated names from the panel; "" = all of them
    numerals: str = "0,1,2,3,4,5,6,7,8,9"  # comma-separated numerals the users teach
    seeds: str = "0,1"  # training seeds per run: two give the intra-user noise
    writer: str = "fast"  # "fast" or "arm": the one owner of the learner's writer (HitlConfig.writer)
    scale: float = 1.0  # fraction of the paper's T and H (1.0: T=800, H=500)
    samples: int = 500  # final samples per run for FID (= MNIST images per numeral)
    groups: int = 2  # runs are trained in this many stacks (it fixes the numbers: keep it to compare)
    workers: int = 2  # processes training the groups (does not change the numbers)
    out: str = "runs/ten_users"  # the study's folder: report, tables, figures, log, work/ (resumes there)
    efficiency_users: int = 3  # users in the query-efficiency experiment (0: skip it)
    efficiency_numerals: int = 2  # numerals per user in the query-efficiency experiment
    efficiency_rounds: int = 30  # rounds of K pairs: 30 x 10 = 300 answers
    permutations: int = 10000  # label permutations of the divergence ratio's permutation test
    human: str = ""  # comma-separated users answered by a person at the terminal (in-process)
    ray: str = ""  # "local" or a Ray address: fan the training groups out as Ray tasks
    arm_workers: int = 0  # with --writer arm: arm worker processes feeding each group's learner,
    #                       through TorchRL's MultiSyncCollector on this machine or, with --ray,
    #                       its RayCollector anywhere in the cluster (0: the group writes itself)
    seed: int = 0  # seed of evaluation sampling and the permutation test
    reward: str = "learned"  # r^HP from H ("learned") or, an upper-bound ablation, the oracle
    #                          users' true utilities ("oracle"; H still learns from the answers)
    h_model: str = "cnn"  # H: the paper's CNN ("cnn"), a Bradley-Terry model linear in style
    #                       descriptors ("descriptors", oracles.style.descriptors; ours), or a
    #                       factory from outside the package, MODULE:FACTORY or FILE.py:FACTORY
    progress: bool = True  # progress on stderr: bars on a terminal, timestamped lines elsewhere
    quiet: bool = False  # no progress at all (as progress = false)
    progress_every: int = 50  # iterations between a group's progress lines when stderr is not a terminal
    logger: str = "csv"  # training curves through TorchRL's loggers: "csv", "tensorboard" (extra) or "none"
    log_every: int = 10  # iterations between the curves' points of D's and G's losses

    def __post_init__(self):
        if self.workers < 1 or self.groups < 1:
            raise ConfigError(f"workers and groups must be >= 1; got {self.workers}, {self.groups}")
        if not 0 < self.scale <= 1.0:
            raise ConfigError(f"scale must lie in (0, 1]; got {self.scale}")
        if self.writer not in WRITERS:
            raise ConfigError(f"writer must be one of {', '.join(WRITERS)}; got {self.writer!r}")
        if self.arm_workers < 0:
            raise ConfigError(f"arm_workers must be >= 0; got {self.arm_workers}")
        if self.arm_workers and self.writer != "arm":
            raise ConfigError("arm_workers needs --writer arm (the workers are pybullet arms)")
        if self.reward not in REWARDS:
            raise ConfigError(f"reward must be one of {', '.join(REWARDS)}; got {self.reward!r}")
        if is_plugin(self.h_model):
            load_plugin(self.h_model, "preference model factory")
        elif self.h_model not in H_MODELS:
            raise ConfigError(f"h_model must be one of {', '.join(H_MODELS)} or MODULE:FACTORY; got {self.h_model!r}")
        if self.reward == "oracle" and self.human:
            raise ConfigError("reward 'oracle' rewards G with the oracle users' true utilities; "
                              f"a person ({self.human}) has none to read")
        if self.samples < 16:
            raise ConfigError(f"samples must be >= 16; got {self.samples}")
        if self.permutations < 1:
            raise ConfigError(f"permutations must be >= 1; got {self.permutations}")
        if self.efficiency_users < 0 or self.efficiency_numerals < 0 or self.efficiency_rounds < 1:
            raise ConfigError("efficiency_users and efficiency_numerals must be >= 0 and efficiency_rounds >= 1; got "
                              f"{self.efficiency_users}, {self.efficiency_numerals}, {self.efficiency_rounds}")
        if self.progress_every < 1 or self.log_every < 1:
            raise ConfigError(f"progress_every and log_every must be >= 1; got {self.progress_every}, "
                              f"{self.log_every}")
        check_logger(self.logger)
        if not self.out.strip():
            raise ConfigError("out must name the study's folder; got an empty one (the study would write into the "
                              "current folder)")
        for what, value in (("seed", self.seed), *(("seeds", s) for s in self.seed_list())):
            why = seed_error(value, what)
            if why:
                raise ConfigError(why)
        self.numeral_list()
        self.user_list()
        self.human_list()

    def shows_progress(self) -> bool:
        """Progress is shown unless ``--quiet`` (or ``--progress false``); never while a person
        answers at this terminal (the prompt is theirs; it numbers the rounds itself)."""
        return self.progress and not self.quiet and not self.human

    def numeral_list(self) -> list[int]:
        nums = _int_list(self.numerals, "numerals")
        if any(not 0 <= n <= 9 for n in nums):
            raise ConfigError(f"numerals must be distinct integers 0-9; got {self.numerals!r}")
        return nums

    def seed_list(self) -> list[int]:
        return _int_list(self.seeds, "seeds")

    def user_list(self) -> list[str]:
        """``--users`` as names (empty: all of the panel's)."""
        return _names(self.users, "users")

    def human_list(self) -> list[str]:
        """``--human``: the users a person answers for at this terminal."""
        return _names(self.human, "human")


def _names(value: str, what: str) -> list[str]:
    names = [n.strip() for n in value.split(",") if n.strip()]
    for n in names:
        try:
            check_user_name(n)
        except ValueError as exc:
            raise ConfigError(f"{what}: {exc}") from None
    if len(set(names)) != len(names):
        raise ConfigError(f"{what}: a name appears twice in {value!r}")
    return names


def hitl_config(study: StudyConfig, base: HitlConfig) -> HitlConfig:
    """The learner's settings for the study: the paper's T and H scaled by ``study.scale``
    (S, K, N unchanged) and the study's writer (``study.writer`` owns it: a different
    ``base.writer`` is refused by the command line before it gets here)."""
    if study.scale == 1.0:
        return replace(base, writer=study.writer)
    T = max(int(round(base.T * study.scale)), 2)
    H = min(int(round(base.H * study.scale)), T - 1)
    return replace(base, T=T, H=H, writer=study.writer)

"""Paper 001, end to end: a GAN-driven robot learns to write six basic Chinese strokes.

``python -m studies.strokes.gan [--out runs/strokes_gan] [--seed 0] [--config file.toml]``

For each stroke type, one generator/discriminator pair (``hitl.strokes.gan``) is trained by
Algorithm 1 of paper 001: per epoch one g-step (128-d noise, G's softmaxes over 784 positions and
20 widths for each of ``T_N`` points, sampling, the robot writes, W(.), D's output as the reward, the
policy-gradient update of eqs. 7-10) and one d-step (as many fresh written strokes as real ones,
eq. 6), in the loop both strokes studies share (``studies.strokes.training``).  The real
strokes are KanjiVG's, drawn with the project's brush (``sim.strokes``).

Our defaults, each a measured lever (``results/ablations/``; ``--paper true`` turns them all off):

* G is cloned from the training strokes before Algorithm 1 (``--imitation 1000``, and 2,000 steps
  for the two left-falling strokes and the right-falling stroke, ``--imitation-types``): each
  stroke's likelihood under the best of one pool of 128 noise draws the batch shares
  (``--imitation-pool 128``; ``--imitation-pool 0 --imitation-samples 16`` is the best of 16 draws
  of its own; ``--imitation 0 --kl-to-start 0`` is the paper's random start).
  ``--imitation-schedule cosine`` anneals the cloning's learning rate from ``--imitation-lr`` to 0.
* Algorithm 1 runs under a penalty on G's divergence from the cloned G (``--kl-to-start 1``, KL
  control; ``0`` lets it walk G off its cloned strokes while D is still at chance).
* G writes ``T_N = 6`` points (paper 001's five, ``--T-N 5``, cut the corner of the
  vertical-turn-right-hook, which writes eight, ``--T-N-types vertical_turn_right_hook:8``), each
  point the centre of one of its pixel's 3x3 cells (``--subpixel 3``; ``1`` is eq. 2's pixel
  centres).
* Model selection on the validation split picks the checkpoint, G or its moving average, and the
  softmaxes' sampling temperature (``--temperatures 1,0.25,0.1``; ``1`` samples as trained, as
  the paper does).

Scale: the paper trains 5,000 to 18,000 epochs per stroke type (section III-B), 64,500 in all;
the default here is a twentieth of each but at least 800 (``epoch_scale = 0.05``, ``min_epochs =
800``: 4,900 epochs in all), in two worker processes (``--workers``).
``--epoch-scale 1 --min-epochs 1`` is the paper's schedule.

Report (``out/``): ``report.md``; ``summary.csv`` (per type, for the generator kept by model
selection on the validation split: its epoch and kind, FID against held-out real strokes with
the start's (untrained, or cloned) and the last epoch's beside it, and its mean over ``kept_draws`` sets of
strokes the kept generator writes after training, the real-vs-real floor, KID, judge accuracy,
variety, distinct images of 64, thickness along the stroke, point order, G's entropy given z);
``checkpoints.csv`` (every checkpoint, G and its moving average: validation and held-out
scores, the latter blank at temperatures below 1 away from the start and the stages unless
``--evaluate-all true``); ``history.csv`` (D's loss and outputs per epoch); ``findings.json`` (the
summary, the goals per type, what selection gains, wall and CPU time, the settings); figures
``stages.png`` (Fig. 4: samples at the early, middle and final stage), ``discriminator.png``
(Fig. 6), ``final_samples.png`` (Fig. 7: the kept generator's strokes next to real ones),
``fid.png`` (FID over training, held out and validation, the kept generator marked).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from hitl.strokes.gan import GanHyper, StrokeGAN, nearest_trajectory
from sim.config import ConfigError
from sim.strokes.types import PAPER_001_TYPES
from studies.strokes.bench import StrokeBench
from studies.strokes.cli import cli, run_stroke_study, type_line
from studies.strokes.config import StrokeStudyConfig, parse_per_type, per_type_exceptions
from studies.strokes.report import (COLUMNS, FigureTitles, findings, kept_row, lever_line, mean_accuracy,
                                    save_common_figures, scores, write_report)
from studies.strokes.training import make_robot, train_stroke_type

# section III-B: "8,000 for the short left-falling stroke, 5,000 for the horizontal stroke,
# 14,500 for the horizontal and left-falling stroke, 14,000 for the right-falling stroke,
# 5,000 for the long left-falling stroke, and ... 18,000 for the [vertical,] turn-right and hook"
PAPER_EPOCHS = {
    "horizontal": 5000,
    "short_left_falling": 8000,
    "horizontal_left_falling": 14500,
    "right_falling": 14000,
    "long_left_falling": 5000,
    "vertical_turn_right_hook": 18000,
}


# paper 001 does not train the horizontal hook (paper 002's type): it gets the epochs of paper 001's
# most complex stroke
OTHER_EPOCHS = max(PAPER_EPOCHS.values())


@dataclass
class StrokesGanConfig(StrokeStudyConfig):
    """Paper 001's study (with the settings both strokes studies share, :class:`StrokeStudyConfig`)."""

    Z: int = 128  # noise dimension (section II-C)
    T_N: int = 6  # trajectory points; paper 001's are 5 (section II-C), --T-N 5
    T_N_types: str = "vertical_turn_right_hook:8"  # "type:points,...": where a type's points differ from T_N (measured)
    R_N: int = 20  # width levels (eq. 1)
    subpixel: int = 3  # each point also picks one of its pixel's 3x3 cells (ours, measured); 1 = eq. 2's pixel centres
    lr_g: float = 5e-4  # G's Adam learning rate
    lr_d: float = 2e-4  # D's Adam learning rate
    entropy_bonus: float = 0.0  # weight of G's softmax entropy given z in the loss (the RL entropy bonus)
    d_arch: str = "mlp"  # D: "mlp" (784-128-1, section II-B) or "cnn" (paper 002's convolutional D; ours)
    imitation: int = 1000  # behaviour cloning steps before Algorithm 1 (measured, results/ablations/; 0 = paper)
    imitation_samples: int = 16  # best of 16 noise draws per demonstration (measured; 1 = plain maximum likelihood)
    imitation_pool: int = 128  # instead: each demonstration the best of one pool of 128 draws (measured; 0 =
    #                            imitation_samples)
    # their own cloning steps (measured, results/ablations/)
    imitation_types: str = "short_left_falling:2000,right_falling:2000,long_left_falling:2000"
    kl_to_start: float = 1.0  # KL(G || the cloned G) in every g-step's loss (measured, results/ablations/; 0 = none,
    #                           the paper's)
    temperatures: str = "1,0.25,0.1"  # softmax temperatures selection may pick (measured, results/ablations/; "1" = as
    #                                   trained)
    epochs: int = 0  # epochs per stroke type; 0 = the paper's epochs (section III-B) x epoch_scale
    epoch_scale: float = 0.05  # the fraction of paper 001's epochs a type trains for (measured; CHANGELOG)
    min_epochs: int = 800  # ... but at least this many epochs per type
    arm: str = "writer4"  # with writer="arm": paper 001 drives four of a 5-DOF arm's joints
    out: str = "runs/strokes_gan"  # the study's folder: report, tables, figures, findings.json

    PAPER_TYPES: ClassVar[tuple[str, ...]] = PAPER_001_TYPES
    PAPER: ClassVar[dict] = {**StrokeStudyConfig.PAPER, "entropy_bonus": 0.0, "d_arch": "mlp", "T_N": 5,
                             "T_N_types": "", "subpixel": 1}

    def __post_init__(self):
        super().__post_init__()
        self.check_positive("Z", "T_N", "R_N")
        self.points_map = parse_per_type(self.T_N_types, "T_N_types")
        self.check_hyper()  # GanHyper's (d_arch, ...)
        if self.epochs < 0 or self.min_epochs < 1 or self.epoch_scale <= 0:
            raise ConfigError(f"epochs must be >= 0, min_epochs >= 1 and epoch_scale > 0; got {self.epochs}, "
                              f"{self.min_epochs}, {self.epoch_scale}")

    def epochs_for(self, name: str) -> int:
        if self.epochs > 0:
            return self.epochs
        return max(self.min_epochs, int(round(PAPER_EPOCHS.get(name, OTHER_EPOCHS) * self.epoch_scale)))

    def points_for(self, name: str) -> int:
        """G's points for the stroke type ``name``: ``T_N``, unless ``T_N_types`` names the type."""
        return self.points_map.get(name, self.T_N)

    def hyper(self, name: str | None = None) -> GanHyper:
        """G's and D's settings for the stroke type ``name`` (its points; ``None``: ``T_N``)."""
        return GanHyper(Z=self.Z, T_N=self.T_N if name is None else self.points_for(name), R_N=self.R_N,
                        subpixel=self.subpixel, lr_g=self.lr_g, lr_d=self.lr_d,
                        entropy_bonus=self.entropy_bonus, d_arch=self.d_arch, **self.levers())


def paper_points(cfg: StrokesGanConfig) -> str:
    """`` (the vertical_turn_right_hook 8; paper 001: 5)``: the types whose points differ from
    ``T_N``, and the paper's count where G writes another, else nothing."""
    paper = cfg.PAPER["T_N"]
    own = per_type_exceptions([n for n in cfg.points_map if n in cfg.type_list], cfg.points_for, cfg.T_N)
    parts = own + ([f"paper 001: {paper}"] if cfg.T_N != paper or own else [])
    return f" ({'; '.join(parts)})" if parts else ""


def subpixel_words(cfg: StrokesGanConfig) -> str:
    """`` on a 84x84 grid (...)`` where G picks cells of pixels (``subpixel`` > 1), else nothing."""
    s = cfg.subpixel
    return f" on a {28 * s}x{28 * s} grid (a {s}x{s} cell of each pixel; paper 001: pixel centres)" if s > 1 else ""


def robot_for(cfg: StrokesGanConfig):
    """The robot writing G's ``T_N`` points: the fast writer or the arm ``cfg.arm``."""
    return make_robot(cfg.writer, cfg.arm, probe_points=cfg.points_for(cfg.type_list[0]))


def train_type(cfg: StrokesGanConfig, bench: StrokeBench, name: str, robot, bar=None) -> dict:
    """Algorithm 1 of paper 001 for one stroke type, with evaluations at the checkpoints."""
    return train_stroke_type(cfg, bench, name,
                             lambda seed: StrokeGAN(robot, cfg.hyper(name), seed=seed,
                                                    human_start=bench.human_starts[name]),
                             bar, measures=lambda gan, net: {"entropy_given_z": gan.entropy_given_z(net=net)})


def summarise(cfg: StrokesGanConfig, bench: StrokeBench, results: list[dict]) -> list[dict]:
    return [{"stroke_type": r["name"], "epochs": r["epochs"], "paper_epochs": PAPER_EPOCHS.get(r["name"]),
             **scores(cfg, bench, r, bench.rewritten_fid(r["name"], cfg.n_eval, cfg.points_for(r["name"]),
                                                         lambda t: nearest_trajectory(t, cfg.R_N, cfg.subpixel))),
             "entropy_given_z": kept_row(r)["entropy_given_z"], "seconds": r["seconds"]}
            for r in results]


FIGURES = FigureTitles(
    stages="Paper 001 Fig. 4: written strokes at the early, middle and final stage (rows)",
    discriminator="Paper 001 Fig. 6: the discriminator over training", d_loss="D loss (eq. 6)",
    final_samples="Paper 001 Fig. 7: real (top row) and the kept generator's strokes (bottom)")


def report(cfg: StrokesGanConfig, bench: StrokeBench, results: list[dict], wall: float, cpu: float) -> dict:
    out = Path(cfg.out)
    summary = summarise(cfg, bench, results)
    save_common_figures(out, bench, results, summary, FIGURES)
    total = sum(s["epochs"] for s in summary)
    paper_total = sum(PAPER_EPOCHS.get(s["stroke_type"], OTHER_EPOCHS) for s in summary)
    name0 = summary[0]["stroke_type"]
    head = [
        "# Paper 001: GAN calligraphy robot, basic strokes", "",
        f"Writer: `{cfg.writer}`{' (' + cfg.arm + ')' if cfg.writer == 'arm' else ''}; seed {cfg.seed}; "
        f"{total} epochs in all ({total / paper_total:.2f} of the paper's {paper_total}); batch N = {cfg.N}; "
        f"G writes T_N = {cfg.T_N} points{paper_points(cfg)}{subpixel_words(cfg)}; "
        f"wall time {wall:.0f} s, CPU time {cpu:.0f} s.",
        lever_line(cfg), "",
        f"Real strokes: {cfg.per_type} per type ({len(bench.train.of(name0))} for D, "
        f"{bench.n_validation(name0)} for model selection, {len(bench.test.of(name0))} held out for FID). "
        f"The FID judge (a stroke-type classifier over all {len(bench.data.names)} types, seed {cfg.judge_seed}; "
        f"not Inception) classifies {100 * bench.judge_accuracy():.1f}% of held-out real strokes correctly.", "",
        COLUMNS,
        "`entropy_given_z`: G's softmax entropy per stroke for a fixed noise z, in nats (48.3 when uniform): how "
        "random one z's sampling is; it says nothing of how strokes differ across z (that is `variety`).", "",
    ]
    closing = (f"Mean accuracy of the kept generators' strokes: {100 * mean_accuracy(summary):.1f}% "
               f"(chance {100 / len(bench.data.names):.1f}%).")
    notes = ("Notes: eq. 7 is printed without the sign gradient ascent needs (eqs. 8-10): G minimises "
             "minus eq. 7.  The reward is D's output with a batch baseline "
             f"(`baseline = {cfg.baseline}`; `none` is eq. 9 as printed).  `--paper true` runs the paper's "
             "algorithm (every lever above off).")
    found = findings(cfg, bench, summary, results, wall, cpu, direction_goal=False)
    return write_report(out, found, head, closing, ["stages", "discriminator", "final_samples", "fid"], notes)


def run_study(cfg: StrokesGanConfig) -> dict:
    return run_stroke_study(cfg, "paper 001 GAN", robot_for, train_type, report)


def summary_lines(f: dict) -> list[str]:
    """What the command line prints: a line per type, then the mean accuracy."""
    return [type_line(s) for s in f["summary"]] + [f"  mean accuracy of kept strokes {f['mean_accuracy']:.3f}"]


def main(argv=None):
    cli(argv, "python -m studies.strokes.gan", __doc__, StrokesGanConfig, "strokes_gan", run_study, summary_lines)


if __name__ == "__main__":
    main()

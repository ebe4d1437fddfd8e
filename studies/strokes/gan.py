"""Paper 001, end to end: a GAN-driven robot learns to write six basic Chinese strokes.

``python -m studies.strokes.gan [--out runs/strokes_gan] [--seed 0] [--config file.toml]``

For each stroke type, one generator/discriminator pair (``hitl.strokes.gan``) is trained by
Algorithm 1 of paper 001: per epoch one g-step (128-d noise, G's softmaxes over 784 positions and
20 widths for each of 5 points, sampling, the robot writes, W(.), D's output as the reward, the
policy-gradient update of eqs. 7-10) and one d-step (as many fresh written strokes as real ones,
eq. 6), in the loop both strokes studies share (``studies.strokes.training``).  The real
strokes are KanjiVG's, drawn with the project's brush (``sim.strokes``).

Scale: the paper trains 5,000 to 18,000 epochs per stroke type (section III-B), 64,500 in all;
the default here is a tenth of each but at least 800 (``epoch_scale = 0.1``, ``min_epochs =
800``: 7,050 epochs in all, 0.11 of the paper's), which runs in a few minutes on two CPU cores.
``--epoch_scale 1 --min_epochs 1`` is the paper's schedule.

Report (``out/``): ``report.md``; ``summary.csv`` (per type: FID against held-out real strokes
untrained / early / middle / final, the real-vs-real FID floor, KID, the fraction of final
strokes the stroke-type judge classifies as their type, D's final output); ``checkpoints.csv``;
``history.csv`` (D's loss and outputs per epoch); figures ``stages.png`` (Fig. 4: samples at the
early, middle and final stage), ``discriminator.png`` (Fig. 6), ``final_samples.png`` (Fig. 7:
final samples next to real ones), ``fid.png``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hitl.strokes.gan import GanHyper, StrokeGAN
from sim.config import ConfigError
from studies.strokes.bench import StrokeBench
from studies.strokes.cli import cli, run_stroke_study, type_line
from studies.strokes.config import StrokeStudyConfig
from studies.strokes.report import (FigureTitles, findings, mean_accuracy, save_common_figures, scores,
                                    write_report)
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


@dataclass
class StrokesGanConfig(StrokeStudyConfig):
    """Paper 001's study (with the settings both strokes studies share, :class:`StrokeStudyConfig`)."""

    Z: int = 128  # noise dimension (section II-C)
    T_N: int = 5  # trajectory points (section II-C)
    R_N: int = 20  # width levels (eq. 1)
    lr_g: float = 5e-4
    lr_d: float = 2e-4
    epochs: int = 0  # per stroke type; 0 = the paper's epochs (section III-B) x epoch_scale,
    epoch_scale: float = 0.1  # but at least min_epochs
    min_epochs: int = 800
    arm: str = "writer4"  # with writer="arm": paper 001 drives four of a 5-DOF arm's joints
    out: str = "runs/strokes_gan"

    def __post_init__(self):
        super().__post_init__()
        self.check_positive("Z", "T_N", "R_N")
        if self.epochs < 0 or self.min_epochs < 1 or self.epoch_scale <= 0:
            raise ConfigError(f"epochs must be >= 0, min_epochs >= 1 and epoch_scale > 0; got {self.epochs}, "
                              f"{self.min_epochs}, {self.epoch_scale}")

    def epochs_for(self, name: str) -> int:
        if self.epochs > 0:
            return self.epochs
        return max(self.min_epochs, int(round(PAPER_EPOCHS[name] * self.epoch_scale)))

    def hyper(self) -> GanHyper:
        return GanHyper(Z=self.Z, T_N=self.T_N, R_N=self.R_N, batch=self.N, lr_g=self.lr_g, lr_d=self.lr_d,
                        baseline=self.baseline)


def robot_for(cfg: StrokesGanConfig):
    """The robot writing G's ``T_N`` points: the fast writer or the arm ``cfg.arm``."""
    return make_robot(cfg.writer, cfg.arm, probe_points=cfg.T_N)


def train_type(cfg: StrokesGanConfig, bench: StrokeBench, name: str, robot, bar=None) -> dict:
    """Algorithm 1 of paper 001 for one stroke type, with evaluations at the checkpoints."""
    return train_stroke_type(cfg, bench, name, lambda seed: StrokeGAN(robot, cfg.hyper(), seed=seed), bar,
                             extras=lambda gan: {"entropy": gan.entropy()})


def summarise(cfg: StrokesGanConfig, bench: StrokeBench, results: list[dict]) -> list[dict]:
    return [{"stroke_type": r["name"], "epochs": r["epochs"], "paper_epochs": PAPER_EPOCHS[r["name"]],
             **scores(cfg, bench, r, "point_order_human"), "entropy_final": r["entropy"], "seconds": r["seconds"]}
            for r in results]


FIGURES = FigureTitles(
    stages="Paper 001 Fig. 4: written strokes at the early, middle and final stage (rows)",
    discriminator="Paper 001 Fig. 6: the discriminator over training", d_loss="D loss (eq. 6)",
    final_samples="Paper 001 Fig. 7: real (top row) and final written strokes (bottom)")


def report(cfg: StrokesGanConfig, bench: StrokeBench, results: list[dict], wall: float) -> dict:
    out = Path(cfg.out)
    summary = summarise(cfg, bench, results)
    save_common_figures(out, bench, results, summary, FIGURES)
    total = sum(s["epochs"] for s in summary)
    paper_total = sum(PAPER_EPOCHS[s["stroke_type"]] for s in summary)
    head = [
        "# Paper 001: GAN calligraphy robot, six basic strokes", "",
        f"Writer: `{cfg.writer}`{' (' + cfg.arm + ')' if cfg.writer == 'arm' else ''}; seed {cfg.seed}; "
        f"{total} epochs in all ({total / paper_total:.2f} of the paper's {paper_total}); batch N = {cfg.N}; "
        f"wall time {wall:.0f} s.",
        f"Real strokes: {cfg.per_type} per type ({len(bench.train.of(summary[0]['stroke_type']))} for D, "
        f"{len(bench.test.of(summary[0]['stroke_type']))} held out for FID). "
        f"The FID judge (stroke-type classifier, seed {cfg.judge_seed}) classifies "
        f"{100 * bench.judge_accuracy():.1f}% of held-out real strokes correctly.", "",
        "FID: written strokes vs held-out real strokes of the same type, both "
        f"{cfg.n_eval} strokes, in the judge's feature space (lower is better; `fid_real_vs_real` is "
        "real against real, the floor).  `accuracy_final`: fraction of final strokes the judge "
        "classifies as their target type (chance 1/6); `empty_final`: fraction with no ink at all.  "
        "`d_written_final`/`d_real_final`: D's mean "
        "output over the last 5% of epochs.  `point_order_human`: fraction of final strokes whose "
        "five points run the human way (paper 001 ignores the point order; section IV).  "
        "`entropy_final`: G's softmax entropy per stroke in nats (48.3 when uniform; near 0: "
        "every noise gives the same stroke).", "",
    ]
    closing = f"Mean accuracy of the final strokes: {100 * mean_accuracy(summary):.1f}% (chance 16.7%)."
    notes = ("Notes: eq. 7 is printed without the sign gradient ascent needs (eqs. 8-10): G minimises "
             "minus eq. 7.  The reward is D's output with a batch baseline "
             f"(`baseline = {cfg.baseline}`; `none` is eq. 9 as printed).")
    return write_report(out, findings(cfg, bench, summary, wall), head, closing,
                        ["stages", "discriminator", "final_samples", "fid"], notes)


def run_study(cfg: StrokesGanConfig) -> dict:
    return run_stroke_study(cfg, "paper 001 GAN", robot_for, train_type, report)


def summary_lines(f: dict) -> list[str]:
    """What the command line prints: a line per type, then the mean final accuracy."""
    return [type_line(s) for s in f["summary"]] + [f"  mean accuracy of final strokes {f['mean_accuracy_final']:.3f}"]


def main(argv=None):
    cli(argv, "python -m studies.strokes.gan", __doc__, StrokesGanConfig, "strokes_gan", run_study, summary_lines)


if __name__ == "__main__":
    main()

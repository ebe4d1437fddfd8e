"""Paper 002, end to end: an LSTM writes Chinese strokes point by point, watching the board.

``python -m studies.strokes.lstm [--out runs/strokes_lstm] [--seed 0] [--writer fast|arm]``

The stroke types are paper 002's (section 3.1 names five of its six: horizontal, short
left-falling, right-falling, vertical-turn-right-hook, horizontal hook; KanjiVG has them all);
``--types`` takes any of the seven of both papers.  For each stroke type, one LSTM generator and
one CNN discriminator (``hitl.strokes.lstm``) are trained by Algorithm 1 of paper 002: per epoch
one g-step (``k`` loops of: the LSTM reads the image written so far, a point is drawn from the
Gaussian around its output, the robot writes the segment to it, the camera images the board;
then D scores the whole stroke and the log-likelihoods of the ``k`` points are pushed up in
proportion, eqs. 13-15) and one d-step (eq. 12), in the loop both strokes studies share
(``studies.strokes.training``).  Paper 002 gives ``k = 2`` loops for the simple strokes, 5 for the
complex ones (section 2.2; which is which is not listed in the paper: ``PAPER_LOOPS`` takes the
straight strokes horizontal, short left-falling and right-falling as simple, the turning or
curving ones as complex); the default is 8 for every type (ours: two points make one straight
segment, which no real short left-falling or right-falling stroke is, and real strokes copied
through five points lie far above the floor for the two hooks, ``results/ablations/``),
``--loops`` changes it and ``--paper true`` restores the paper's.  Model selection also picks
the sampling temperature (``--temperatures``, default 1, 0.5, 0.25, 0.1: the Gaussian's spread at
1, half, a quarter, a tenth).  Before Algorithm 1 the LSTM is cloned from the training strokes
(``--imitation 1500 --imitation-samples 8``, ours; ``--imitation 0`` is the paper's random start).
``--kl-to-start w`` (an option, off) adds the GAN's KL control, ``w`` times the Gaussians' KL from
the cloned LSTM along the boards written.

The robot is the fast writer, or with ``--writer arm`` paper 002's 3-DOF arm in pybullet
(closed-form inverse kinematics, eqs. 5-8, ``sim.kinematics``), which writes every loop's
segment in the physics simulation (far slower than the fast writer; use fewer epochs).

Scale: paper 002 does not give its number of epochs (paper 001, its predecessor, trains 5,000 to
18,000 per type); the default is 900 epochs per type at batch 64 after 1,500 cloning steps, in two
worker processes (``--workers``).

Report (``out/``): ``report.md``; ``summary.csv`` (per type, for the generator kept by model
selection on the validation split: its epoch and kind, FID against held-out real strokes with
the start's (untrained, or cloned) and the last epoch's beside it, and its mean over ``kept_draws`` sets of
strokes the kept generator writes after training, the real-vs-real floor, KID, judge accuracy,
variety, distinct images of 64, thickness along the stroke, the fraction written in KanjiVG's
point order); ``checkpoints.csv`` (held-out scores blank where the GAN's are); ``history.csv``;
``findings.json`` (with the goals per
type, what selection gains, wall and CPU time); figures ``loops.png`` (Fig. 6: the image after
each loop, early / middle / final stage), ``stages.png``, ``discriminator.png`` (Fig. 7),
``final_samples.png`` (Fig. 8: ten strokes of the kept generator per type next to real ones),
``fid.png`` (FID over training, the kept generator marked).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from hitl.strokes.lstm import LstmHyper, StrokeLSTMGAN
from sim.config import ConfigError
from sim.strokes.loop_camera import LoopCamera
from sim.strokes.types import PAPER_002_TYPES
from studies.strokes.bench import StrokeBench
from studies.strokes.cli import cli, run_stroke_study, type_line
from studies.strokes.config import StrokeStudyConfig, parse_per_type
from studies.strokes.report import (COLUMNS, STAGES, FigureTitles, findings, lever_line, mean_accuracy,
                                    pad_columns, save_common_figures, save_panels, scores, write_report)
from studies.strokes.training import make_robot, train_stroke_type

# section 2.2: 2 loops for the simple strokes, 5 for the complex ones (which is which: module docstring)
PAPER_LOOPS = ("horizontal:2,short_left_falling:2,right_falling:2,"
               "horizontal_left_falling:5,long_left_falling:5,vertical_turn_right_hook:5,horizontal_hook:5")
# ours: 8 for every type; two points make a straight segment, and real strokes rewritten through two
# or five points lie far above the real floor for some types (StrokeBench.rewritten_fid)
DEFAULT_LOOPS = ",".join(f"{part.split(':')[0]}:8" for part in PAPER_LOOPS.split(","))


def parse_loops(spec: str) -> dict[str, int]:
    """``"name:k,name:k"`` -> loops per stroke type; every type must be given."""
    return parse_per_type(spec, "loops", every=True)


@dataclass
class StrokesLstmConfig(StrokeStudyConfig):
    """Paper 002's study (with the settings both strokes studies share, :class:`StrokeStudyConfig`)."""

    hidden: int = 60  # LSTM hidden units (section 2.2)
    fc_hidden: int = 64  # f's first layer (eq. 2)
    loops: str = DEFAULT_LOOPS  # k per type: 8 for all (ours); PAPER_LOOPS: 2 simple, 5 complex (section 2.2)
    sigma: float = 1.0  # Gaussian std of x and y in paper units (eqs. 3-4)
    sigma_z: float = 1.0  # Gaussian std of the press z; sigma * t_z / 28 scales it like x and y (eq. 4's t)
    t_z: float = 4.0  # eq. 4's t = (28, 28, t_z): the largest brush press
    step_noise: int = 0  # noise numbers appended to the LSTM's input at every loop; 0 = the paper (c_0 only)
    direction: float = 1.0  # the start reward's weight (measured: every type in KanjiVG's order; 0 = paper)
    diversity: float = 0.5  # the entropy reward's weight (measured: variety >= 0.7 for every type; 0 = paper)
    imitation: int = 1500  # behaviour cloning steps before Algorithm 1 (measured, results/ablations/; 0 = paper)
    imitation_samples: int = 8  # best of 8 noise draws per demonstration (measured; 1 = plain maximum likelihood)
    lr_g: float = 3e-4  # G's (the LSTM's) Adam learning rate
    lr_d: float = 1e-4  # D's Adam learning rate
    epochs: int = 900  # per stroke type (measured, results/ablations/)
    loop_view: str = "frame"  # the loop camera: "frame" (fixed board frame) or "trimmed" (W)
    loop_threshold: float = 0.5  # binarise the loop image (section 3.2); <= 0: keep grey levels
    arm: str = "three_dof"  # with writer="arm": paper 002's 3-DOF arm
    out: str = "runs/strokes_lstm"  # the study's folder: report, tables, figures, findings.json

    PAPER_TYPES: ClassVar[tuple[str, ...]] = PAPER_002_TYPES
    temperatures: str = "1,0.5,0.25,0.1"  # sampling temperatures selection may pick (measured; "1" = as trained)
    PAPER: ClassVar[dict] = {**StrokeStudyConfig.PAPER, "step_noise": 0, "loops": PAPER_LOOPS}

    def __post_init__(self):
        super().__post_init__()
        self.loop_map = parse_loops(self.loops)
        if self.loop_view not in LoopCamera.VIEWS:
            raise ConfigError(f"loop_view must be one of {', '.join(LoopCamera.VIEWS)}; got {self.loop_view!r}")
        self.check_positive("hidden", "fc_hidden", "epochs")
        if self.sigma <= 0 or self.sigma_z <= 0 or self.t_z <= 0 or self.step_noise < 0:
            raise ConfigError(f"sigma, sigma_z and t_z must be positive, step_noise >= 0; got {self.sigma}, "
                              f"{self.sigma_z}, {self.t_z}, {self.step_noise}")
        self.check_hyper()  # LstmHyper's (imitation_pool, ...)

    def epochs_for(self, name: str) -> int:
        return self.epochs

    def hyper(self) -> LstmHyper:
        return LstmHyper(hidden=self.hidden, fc_hidden=self.fc_hidden, t=(28.0, 28.0, self.t_z), sigma=self.sigma,
                         sigma_z=self.sigma_z,
                         step_noise=self.step_noise, lr_g=self.lr_g, lr_d=self.lr_d, **self.levers())

    def camera(self) -> LoopCamera:
        return LoopCamera(view=self.loop_view, threshold=self.loop_threshold if self.loop_threshold > 0 else None)


def robot_for(cfg: StrokesLstmConfig):
    """The robot in the loop: the fast writer, or paper 002's 3-DOF arm (``sim.arm``, eqs. 5-8)."""
    return make_robot(cfg.writer, cfg.arm)


def train_type(cfg: StrokesLstmConfig, bench: StrokeBench, name: str, robot, bar=None) -> dict:
    """Algorithm 1 of paper 002 for one stroke type, with evaluations at the checkpoints."""
    k = cfg.loop_map[name]
    r = train_stroke_type(cfg, bench, name, lambda seed: StrokeLSTMGAN(
        robot, bench.mean_image(name), k, cfg.hyper(), camera=cfg.camera(), seed=seed,
        human_start=bench.human_starts[name]), bar)
    return {**r, "k": k}


def summarise(cfg: StrokesLstmConfig, bench: StrokeBench, results: list[dict]) -> list[dict]:
    return [{"stroke_type": r["name"], "loops_k": r["k"], "epochs": r["epochs"],
             **scores(cfg, bench, r, bench.rewritten_fid(r["name"], cfg.n_eval, r["k"])),
             "seconds": r["seconds"]} for r in results]


FIGURES = FigureTitles(
    stages="Written strokes at the early, middle and final stage (rows)",
    discriminator="Paper 002 Fig. 7: the discriminator over training", d_loss="D loss (eq. 12)",
    final_samples="Paper 002 Fig. 8: real (top row) and the kept generator's strokes (bottom)")


def loop_images(rollout) -> np.ndarray:
    """Three strokes' boards after each loop, then their W(.) images: ``[3, k + 1, 28, 28]``."""
    return np.concatenate([rollout.frames[:3, :, 0], rollout.images[:3]], 1)


def report(cfg: StrokesLstmConfig, bench: StrokeBench, results: list[dict], wall: float, cpu: float) -> dict:
    out = Path(cfg.out)
    summary = summarise(cfg, bench, results)
    width = max(r["k"] for r in results) + 1
    loop_panels = {}
    for r in results:
        for s in STAGES:
            loop_panels[f"{r['name']} ({s})"] = pad_columns(loop_images(r["stages"][s]), width)
    save_panels(out / "loops.png", loop_panels,
                "Paper 002 Fig. 6: the board after each loop (columns), then the W(.) image given to D",
                ncols=3)
    save_common_figures(out, bench, results, summary, FIGURES)
    mean_dir = float(np.nanmean([s["direction"] for s in summary]))
    writer = f"`{cfg.writer}`" + (f" ({cfg.arm}, closed-form IK)" if cfg.writer == "arm" else "")
    name0 = summary[0]["stroke_type"]
    head = [
        "# Paper 002: LSTM closed-loop writer, basic strokes", "",
        f"Writer: {writer}; loop camera: `{cfg.loop_view}`; seed {cfg.seed}; {cfg.epochs} epochs per type, "
        f"batch N = {cfg.N}; step noise {cfg.step_noise}; wall time {wall:.0f} s, CPU time {cpu:.0f} s.",
        lever_line(cfg), "",
        f"Real strokes: {cfg.per_type} per type ({len(bench.train.of(name0))} for D, "
        f"{bench.n_validation(name0)} for model selection, {len(bench.test.of(name0))} held out for FID). "
        f"The FID judge (a stroke-type classifier over all {len(bench.data.names)} types, seed {cfg.judge_seed}; "
        f"not Inception) classifies {100 * bench.judge_accuracy():.1f}% of held-out real strokes correctly.", "",
        COLUMNS, "",
    ]
    closing = (f"Mean accuracy of the kept generators' strokes: {100 * mean_accuracy(summary):.1f}% "
               f"(chance {100 / len(bench.data.names):.1f}%); mean fraction written in KanjiVG's point order: "
               f"{100 * mean_dir:.1f}%.")
    loops_said = "the paper's (2 simple, 5 complex)" if cfg.loops == PAPER_LOOPS else cfg.loops
    notes = ("Notes: eqs. 11-12 print `sigmoid` where the GAN loss has `log`, eqs. 13-14 a product of "
             "log-likelihoods where the text means the log of their product (a sum); eq. 4's covariance is read "
             "in paper units (std `sigma`), see `hitl/strokes/lstm.py`.  The loop image is the fixed board frame "
             "(`loop_view = frame`) so that the LSTM sees where the pen is; D sees W(.) of the stroke, as the real "
             "strokes are.  Loops per type (`loops_k`): "
             f"{loops_said}.  "
             "`--paper true` runs the paper's algorithm (every lever above off, no step noise, its 2/5 loops, "
             "sampling as trained).")
    found = findings(cfg, bench, summary, results, wall, cpu, direction_goal=True)
    found["mean_direction"] = mean_dir
    return write_report(out, found, head, closing, ["loops", "stages", "discriminator", "final_samples", "fid"], notes)


def run_study(cfg: StrokesLstmConfig) -> dict:
    return run_stroke_study(cfg, "paper 002 LSTM", robot_for, train_type, report)


def summary_lines(f: dict) -> list[str]:
    """What the command line prints: a line per type (with its loops and writing direction), then the means."""
    lines = [type_line(s, f" k={s['loops_k']}", f"  direction {s['direction']:.2f}") for s in f["summary"]]
    return lines + [f"  mean accuracy {f['mean_accuracy']:.3f}, mean direction {f['mean_direction']:.3f}"]


def main(argv=None):
    cli(argv, "python -m studies.strokes.lstm", __doc__, StrokesLstmConfig, "strokes_lstm", run_study, summary_lines)


if __name__ == "__main__":
    main()

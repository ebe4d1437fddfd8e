"""Paper 001, end to end: a GAN-driven robot learns to write six basic Chinese strokes.

``python -m studies.strokes_gan [--out runs/strokes_gan] [--seed 0] [--config file.toml]``

For each stroke type, one generator/discriminator pair (``hitl.strokes_gan``) is trained by
Algorithm 1 of paper 001: per epoch one g-step (128-d noise, G's softmaxes over 784 positions and
20 widths for each of 5 points, sampling, the robot writes, W(.), D's output as the reward, the
policy-gradient update of eqs. 7-10) and one d-step (as many fresh written strokes as real ones,
eq. 6).  The real strokes are KanjiVG's, drawn with the project's brush (``sim.strokes``).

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

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from sim.config import ConfigError
from hitl.strokes_gan import BASELINES, GanHyper, StrokeGAN
from sim.strokes import StrokeTypeError
from sim.writers import WRITERS, make_writer
from studies.strokes_report import (KVG_CREDIT, StrokeBench, cli, direction_fraction, dump_json, parse_types,
                                    save_discriminator_curves, save_fid_curves, save_panels, stage_points,
                                    stages, start_study, summary_markdown, train_types, type_seed,
                                    write_tables)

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
class StrokesGanConfig:
    types: str = "all"  # comma-separated stroke types, or "all"
    Z: int = 128  # noise dimension (section II-C)
    T_N: int = 5  # trajectory points (section II-C)
    R_N: int = 20  # width levels (eq. 1)
    N: int = 64  # strokes per g-step; fakes per d-step equal the real ones
    lr_g: float = 5e-4
    lr_d: float = 2e-4
    baseline: str = "normalised"  # "none" is eq. 9 as printed
    g_steps: int = 1  # per epoch (Algorithm 1)
    d_steps: int = 1
    epochs: int = 0  # per stroke type; 0 = the paper's epochs (section III-B) x epoch_scale,
    epoch_scale: float = 0.1  # but at least min_epochs
    min_epochs: int = 800
    per_type: int = 800  # real strokes per type (paper: "more than 500"); 3/4 train, 1/4 held out
    n_eval: int = 200  # strokes written per checkpoint for FID/KID/accuracy (= held-out per type)
    checkpoints: int = 8  # evaluations after the start, evenly spaced
    writer: str = "fast"  # "fast" or "arm"
    arm: str = "writer4"  # with writer="arm": paper 001 drives four of a 5-DOF arm's joints
    data_seed: int = 0  # which KanjiVG strokes, their split and the judge: fixed across learner seeds
    judge_seed: int = 202  # the stroke-type classifier (FID features), never the discriminator
    seed: int = 0
    threads: int = 1
    out: str = "runs/strokes_gan"
    progress: bool = True

    def __post_init__(self):
        try:
            self.type_list = parse_types(self.types)
        except StrokeTypeError as exc:
            raise ConfigError(str(exc)) from None
        if self.baseline not in BASELINES:
            raise ConfigError(f"baseline must be one of {', '.join(BASELINES)}; got {self.baseline!r}")
        if self.writer not in WRITERS:
            raise ConfigError(f"writer must be one of {', '.join(WRITERS)}; got {self.writer!r}")
        for name in ("Z", "T_N", "R_N", "N", "g_steps", "d_steps", "per_type", "checkpoints", "threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1; got {getattr(self, name)}")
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

    def settings(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("progress", "out")}


def make_write(cfg: StrokesGanConfig):
    kw = {"arm": cfg.arm} if cfg.writer == "arm" else {}
    writer = make_writer(cfg.writer, n_points=cfg.T_N, **kw)
    return writer, (lambda xi: writer.write(xi).images)


def train_type(cfg: StrokesGanConfig, bench: StrokeBench, name: str, write, bar=None) -> dict:
    """Algorithm 1 for one stroke type, with evaluations at the checkpoints."""
    seed = type_seed(cfg.seed, name)
    gan = StrokeGAN(write, cfg.hyper(), seed=seed)
    real = torch.as_tensor(bench.real(name))
    pick = torch.Generator().manual_seed(seed + 7)  # which real images each d-step sees
    epochs = cfg.epochs_for(name)
    marks = set(stage_points(epochs, cfg.checkpoints))
    hist = {k: [] for k in ("iteration", "d_loss", "d_real", "d_fake", "reward")}
    checks, shown = [], {}
    final = None
    t0 = time.time()
    for it in range(epochs + 1):
        if it in marks:
            ev = torch.Generator().manual_seed(seed + 11)  # the same noise at every checkpoint
            traj, imgs = gan.generate(cfg.n_eval, gen=ev)
            row = {"iteration": it, **bench.evaluate(name, imgs, seed=seed)}
            row["direction"] = direction_fraction(traj, bench.human_starts[name])
            checks.append(row)
            shown[it] = imgs[:9, 0]
            final = (traj, imgs)
        if it == epochs:
            break
        for _ in range(cfg.g_steps):
            g = gan.g_step()
        for _ in range(cfg.d_steps):
            d = gan.d_step(real[torch.randint(len(real), (cfg.N,), generator=pick)])
        hist["iteration"].append(it + 1)
        for k, v in {**g, **d}.items():
            if k in hist:
                hist[k].append(v)
        if bar is not None:
            bar.update(1)
    stage_imgs = {k: shown[v] for k, v in stages(epochs, cfg.checkpoints).items()}
    return {"name": name, "epochs": epochs, "history": hist, "checkpoints": checks, "stages": stage_imgs,
            "final_trajectories": final[0], "final_images": final[1], "seconds": time.time() - t0,
            "entropy": gan.entropy()}


def summarise(cfg: StrokesGanConfig, bench: StrokeBench, results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        name, cks = r["name"], r["checkpoints"]
        st = stages(r["epochs"], cfg.checkpoints)
        at = {c["iteration"]: c for c in cks}
        tail = max(1, len(r["history"]["d_fake"]) // 20)
        rows.append({
            "stroke_type": name, "epochs": r["epochs"], "paper_epochs": PAPER_EPOCHS[name],
            "fid_untrained": at[0]["fid"], "fid_early": at[st["early"]]["fid"], "fid_middle": at[st["middle"]]["fid"],
            "fid_final": at[st["final"]]["fid"], "fid_real_vs_real": bench.real_floor(name, cfg.n_eval),
            "kid_final": at[st["final"]]["kid"], "accuracy_final": at[st["final"]]["accuracy"],
            "empty_final": at[st["final"]]["empty"],
            "d_written_final": float(np.mean(r["history"]["d_fake"][-tail:])),
            "d_real_final": float(np.mean(r["history"]["d_real"][-tail:])),
            "point_order_human": at[st["final"]]["direction"], "entropy_final": r["entropy"],
            "seconds": r["seconds"],
        })
    return rows


def report(cfg: StrokesGanConfig, bench: StrokeBench, results: list[dict], wall: float) -> dict:
    out = Path(cfg.out)
    summary = summarise(cfg, bench, results)
    checks = {r["name"]: r["checkpoints"] for r in results}
    hist = {r["name"]: r["history"] for r in results}
    write_tables(out, summary, checks, hist)
    save_panels(out / "stages.png", {r["name"]: np.stack([r["stages"][s] for s in ("early", "middle", "final")])
                                     for r in results},
                "Paper 001 Fig. 4: written strokes at the early, middle and final stage (rows)")
    save_discriminator_curves(out / "discriminator.png", hist, "Paper 001 Fig. 6: the discriminator over training",
                              "D loss (eq. 6)")
    panels = {}
    for r in results:
        real = bench.test.of(r["name"]).images[:10, 0]
        panels[r["name"]] = np.stack([real, r["final_images"][:10, 0]])
    save_panels(out / "final_samples.png", panels,
                "Paper 001 Fig. 7: real (top row) and final written strokes (bottom)",
                ncols=2)
    save_fid_curves(out / "fid.png", checks, {s["stroke_type"]: s["fid_real_vs_real"] for s in summary},
                    "FID of written strokes")
    mean_acc = float(np.mean([s["accuracy_final"] for s in summary]))
    findings = {"summary": summary, "mean_accuracy_final": mean_acc, "judge_accuracy_real": bench.judge_accuracy(),
                "wall_seconds": wall, "config": cfg.settings()}
    total = sum(s["epochs"] for s in summary)
    paper_total = sum(PAPER_EPOCHS[s["stroke_type"]] for s in summary)
    lines = [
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
        summary_markdown(summary), "",
        f"Mean accuracy of the final strokes: {100 * mean_acc:.1f}% (chance 16.7%).", "",
        "![stages](stages.png)", "", "![discriminator](discriminator.png)", "",
        "![final samples](final_samples.png)", "", "![fid](fid.png)", "",
        "Notes: eq. 7 is printed without the sign gradient ascent needs (eqs. 8-10): G minimises "
        "minus eq. 7.  The reward is D's output with a batch baseline "
        f"(`baseline = {cfg.baseline}`; `none` is eq. 9 as printed).", "", KVG_CREDIT, "",
    ]
    (out / "report.md").write_text("\n".join(lines))
    dump_json(out / "findings.json", findings)
    return findings


def run_study(cfg: StrokesGanConfig) -> dict:
    t0 = time.time()
    bench = start_study(cfg)
    writer, write = make_write(cfg)
    results = train_types(cfg.type_list, lambda name, bar: train_type(cfg, bench, name, write, bar),
                          sum(cfg.epochs_for(n) for n in cfg.type_list), "paper 001 GAN", cfg.progress,
                          writer.close)
    return report(cfg, bench, results, time.time() - t0)


def _summary_lines(f: dict) -> list[str]:
    return [f"  {s['stroke_type']:26s} FID {s['fid_untrained']:8.1f} -> {s['fid_final']:7.1f} "
            f"(real {s['fid_real_vs_real']:5.1f})  accuracy {s['accuracy_final']:.2f}" for s in f["summary"]] + \
        [f"  mean accuracy of final strokes {f['mean_accuracy_final']:.3f}"]


def main(argv=None):
    cli(argv, "python -m studies.strokes_gan", __doc__, StrokesGanConfig, "strokes_gan", run_study, _summary_lines)


if __name__ == "__main__":
    main()

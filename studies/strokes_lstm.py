"""Paper 002, end to end: an LSTM writes Chinese strokes point by point, watching the board.

``python -m studies.strokes_lstm [--out runs/strokes_lstm] [--seed 0] [--writer fast|arm]``

For each stroke type, one LSTM generator and one CNN discriminator (``hitl.strokes_lstm``) are
trained by Algorithm 1 of paper 002: per epoch one g-step (``k`` loops of: the LSTM reads the
image written so far, a point is drawn from the Gaussian around its output, the robot writes the
segment to it, the camera images the board; then D scores the whole stroke and the
log-likelihoods of the ``k`` points are pushed up in proportion, eqs. 13-15) and one d-step
(eq. 12).  ``k = 2`` loops for the simple strokes, 5 for the complex ones (section 2.2; which
is which is not listed in the paper: here the straight strokes horizontal, short left-falling
and right-falling are simple, the turning or curving ones complex; ``--loops`` changes it).

The robot is the fast writer, or with ``--writer arm`` paper 002's 3-DOF arm in pybullet
(closed-form inverse kinematics, eqs. 5-8, ``sim.kinematics``), which writes every loop's
segment in the physics simulation (about 20x slower than the fast writer; use fewer epochs).

Scale: paper 002 does not give its number of epochs (paper 001, its predecessor, trains 5,000 to
18,000 per type); the default, 600 epochs per type at batch 64, runs in a few minutes on two CPU
cores.

Report (``out/``): ``report.md``; ``summary.csv`` (per type: FID untrained / early / middle /
final against held-out real strokes, the real-vs-real floor, KID, the fraction of final strokes
classified as their type, D's final outputs, and the fraction written in the human direction);
``checkpoints.csv``; ``history.csv``; figures ``loops.png`` (Fig. 6: the image after each loop,
early / middle / final stage), ``stages.png``, ``discriminator.png`` (Fig. 7),
``final_samples.png`` (Fig. 8: ten final strokes per type next to real ones), ``fid.png``.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from sim.config import ConfigError
from hitl.strokes_lstm import BASELINES, LstmHyper, StrokeLSTMGAN
from sim.strokes import STROKE_NAMES, LoopCamera, StrokeTypeError, stroke_type
from sim.writers import WRITERS, make_writer
from studies.strokes_report import (KVG_CREDIT, StrokeBench, cli, direction_fraction, dump_json, pad_columns,
                                    parse_types, save_discriminator_curves, save_fid_curves, save_panels,
                                    stage_points, stages, start_study, summary_markdown, train_types,
                                    type_seed, write_tables)

DEFAULT_LOOPS = ("horizontal:2,short_left_falling:2,right_falling:2,"
                 "horizontal_left_falling:5,long_left_falling:5,vertical_turn_right_hook:5")


def parse_loops(spec: str) -> dict[str, int]:
    """``"name:k,name:k"`` -> loops per stroke type; every type must be given."""
    out = {}
    for part in [p for p in spec.split(",") if p.strip()]:
        if ":" not in part:
            raise ConfigError(f"loops entry {part!r} must look like 'stroke_type:k'")
        name, k = part.rsplit(":", 1)
        try:
            kind = stroke_type(name)
        except StrokeTypeError as exc:
            raise ConfigError(str(exc)) from None
        try:
            out[kind.name] = int(k)
        except ValueError:
            raise ConfigError(f"loops for {kind.name} must be an integer; got {k!r}") from None
        if out[kind.name] < 1:
            raise ConfigError(f"loops for {kind.name} must be >= 1; got {k}")
    missing = [n for n in STROKE_NAMES if n not in out]
    if missing:
        raise ConfigError(f"loops spec lacks {', '.join(missing)}")
    return out


class PrefixWriter:
    """The robot for the loop: writes ``[B, n, 3]`` for any ``n`` (one writer per length, made
    on first use, so the arm writer's point-count check stays intact)."""

    def __init__(self, name: str, **kwargs):
        self.name = name
        self.kwargs = kwargs
        self.writers = {}

    def __call__(self, xi):
        n = int(np.asarray(xi).shape[1])
        if n not in self.writers:
            self.writers[n] = make_writer(self.name, n_points=n, **self.kwargs)
        return self.writers[n].write(xi)

    def close(self):
        for w in self.writers.values():
            w.close()
        self.writers.clear()


def make_robot(writer: str, arm: str = "three_dof") -> PrefixWriter:
    """The robot of paper 002: the fast writer, or the 3-DOF arm (``sim.arm``, eqs. 5-8)."""
    if writer == "fast":
        return PrefixWriter("fast")
    try:
        from sim.arm import ArmWriter  # noqa: F401  (pybullet, and the arm issue's module)
        from sim.kinematics import ThreeDofArm  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"writer 'arm' needs sim.arm and sim.kinematics (paper 002's 3-DOF arm): {exc}") from None
    robot = PrefixWriter("arm", arm=arm)
    robot(np.full((1, 1, 3), 14.0, np.float32))  # fail now, not mid-training, if the arm cannot start
    return robot


@dataclass
class StrokesLstmConfig:
    types: str = "all"  # comma-separated stroke types, or "all"
    hidden: int = 60  # LSTM hidden units (section 2.2)
    fc_hidden: int = 64  # f's first layer (eq. 2)
    loops: str = DEFAULT_LOOPS  # k per type: 2 simple, 5 complex (section 2.2)
    sigma: float = 1.0  # Gaussian std in paper units (eqs. 3-4, identity covariance)
    t_z: float = 4.0  # eq. 4's t = (28, 28, t_z): the largest brush press
    N: int = 64  # strokes per g-step; fakes per d-step equal the real ones
    lr_g: float = 3e-4
    lr_d: float = 1e-4
    baseline: str = "normalised"
    g_steps: int = 1
    d_steps: int = 1
    epochs: int = 600  # per stroke type
    loop_view: str = "frame"  # the loop camera: "frame" (fixed board frame) or "trimmed" (W)
    loop_threshold: float = 0.5  # binarise the loop image (section 3.2); <= 0: keep grey levels
    per_type: int = 800
    n_eval: int = 200
    checkpoints: int = 8
    writer: str = "fast"  # "fast" or "arm" (paper 002's 3-DOF arm)
    arm: str = "three_dof"
    data_seed: int = 0  # which KanjiVG strokes, their split and the judge: fixed across learner seeds
    judge_seed: int = 202
    seed: int = 0
    threads: int = 1
    out: str = "runs/strokes_lstm"
    progress: bool = True

    def __post_init__(self):
        try:
            self.type_list = parse_types(self.types)
        except StrokeTypeError as exc:
            raise ConfigError(str(exc)) from None
        self.loop_map = parse_loops(self.loops)
        if self.baseline not in BASELINES:
            raise ConfigError(f"baseline must be one of {', '.join(BASELINES)}; got {self.baseline!r}")
        if self.writer not in WRITERS:
            raise ConfigError(f"writer must be one of {', '.join(WRITERS)}; got {self.writer!r}")
        if self.loop_view not in LoopCamera.VIEWS:
            raise ConfigError(f"loop_view must be one of {', '.join(LoopCamera.VIEWS)}; got {self.loop_view!r}")
        for name in ("hidden", "fc_hidden", "N", "g_steps", "d_steps", "epochs", "per_type", "checkpoints",
                     "threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1; got {getattr(self, name)}")
        if self.sigma <= 0 or self.t_z <= 0:
            raise ConfigError(f"sigma and t_z must be positive; got {self.sigma}, {self.t_z}")

    def hyper(self) -> LstmHyper:
        return LstmHyper(hidden=self.hidden, fc_hidden=self.fc_hidden, t=(28.0, 28.0, self.t_z), sigma=self.sigma,
                         batch=self.N, lr_g=self.lr_g, lr_d=self.lr_d, baseline=self.baseline)

    def camera(self) -> LoopCamera:
        return LoopCamera(view=self.loop_view, threshold=self.loop_threshold if self.loop_threshold > 0 else None)

    def settings(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("progress", "out")}


def train_type(cfg: StrokesLstmConfig, bench: StrokeBench, name: str, robot, bar=None) -> dict:
    """Algorithm 1 of paper 002 for one stroke type, with evaluations at the checkpoints."""
    seed = type_seed(cfg.seed, name)
    k = cfg.loop_map[name]
    gan = StrokeLSTMGAN(robot, bench.mean_image(name), k, cfg.hyper(), camera=cfg.camera(), seed=seed)
    real = torch.as_tensor(bench.real(name))
    pick = torch.Generator().manual_seed(seed + 7)
    marks = set(stage_points(cfg.epochs, cfg.checkpoints))
    hist = {k_: [] for k_ in ("iteration", "d_loss", "d_real", "d_fake", "reward")}
    checks, shown, loops_shown = [], {}, {}
    final = None
    t0 = time.time()
    for it in range(cfg.epochs + 1):
        if it in marks:
            ev = torch.Generator().manual_seed(seed + 11)
            r = gan.generate(cfg.n_eval, gen=ev)
            row = {"iteration": it, **bench.evaluate(name, r.images, seed=seed)}
            row["direction"] = direction_fraction(r.points, bench.human_starts[name])
            checks.append(row)
            shown[it] = r.images[:9, 0]
            loops_shown[it] = np.concatenate([r.frames[:3, :, 0], r.images[:3]], 1)  # [3, k + 1, 28, 28]
            final = r
        if it == cfg.epochs:
            break
        for _ in range(cfg.g_steps):
            g = gan.g_step()
        for _ in range(cfg.d_steps):
            d = gan.d_step(real[torch.randint(len(real), (cfg.N,), generator=pick)])
        hist["iteration"].append(it + 1)
        for key, v in {**g, **d}.items():
            if key in hist:
                hist[key].append(v)
        if bar is not None:
            bar.update(1)
    st = stages(cfg.epochs, cfg.checkpoints)
    return {"name": name, "k": k, "epochs": cfg.epochs, "history": hist, "checkpoints": checks,
            "stages": {s: shown[v] for s, v in st.items()}, "loops": {s: loops_shown[v] for s, v in st.items()},
            "final": final, "seconds": time.time() - t0}


def summarise(cfg: StrokesLstmConfig, bench: StrokeBench, results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        name = r["name"]
        st = stages(r["epochs"], cfg.checkpoints)
        at = {c["iteration"]: c for c in r["checkpoints"]}
        tail = max(1, len(r["history"]["d_fake"]) // 20)
        rows.append({
            "stroke_type": name, "loops_k": r["k"], "epochs": r["epochs"],
            "fid_untrained": at[0]["fid"], "fid_early": at[st["early"]]["fid"], "fid_middle": at[st["middle"]]["fid"],
            "fid_final": at[st["final"]]["fid"], "fid_real_vs_real": bench.real_floor(name, cfg.n_eval),
            "kid_final": at[st["final"]]["kid"], "accuracy_final": at[st["final"]]["accuracy"],
            "empty_final": at[st["final"]]["empty"],
            "d_written_final": float(np.mean(r["history"]["d_fake"][-tail:])),
            "d_real_final": float(np.mean(r["history"]["d_real"][-tail:])),
            "human_direction_final": at[st["final"]]["direction"], "seconds": r["seconds"],
        })
    return rows


def report(cfg: StrokesLstmConfig, bench: StrokeBench, results: list[dict], wall: float) -> dict:
    out = Path(cfg.out)
    summary = summarise(cfg, bench, results)
    checks = {r["name"]: r["checkpoints"] for r in results}
    hist = {r["name"]: r["history"] for r in results}
    write_tables(out, summary, checks, hist)
    loop_panels = {}
    width = max(r["k"] for r in results) + 1
    for r in results:
        for s in ("early", "middle", "final"):
            loop_panels[f"{r['name']} ({s})"] = pad_columns(r["loops"][s], width)
    save_panels(out / "loops.png", loop_panels,
                "Paper 002 Fig. 6: the board after each loop (columns), then the W(.) image given to D",
                ncols=3)
    save_panels(out / "stages.png", {r["name"]: np.stack([r["stages"][s] for s in ("early", "middle", "final")])
                                     for r in results},
                "Written strokes at the early, middle and final stage (rows)")
    save_discriminator_curves(out / "discriminator.png", hist, "Paper 002 Fig. 7: the discriminator over training",
                              "D loss (eq. 12)")
    panels = {r["name"]: np.stack([bench.test.of(r["name"]).images[:10, 0], r["final"].images[:10, 0]])
              for r in results}
    save_panels(out / "final_samples.png", panels,
                "Paper 002 Fig. 8: real (top row) and final written strokes (bottom)")
    save_fid_curves(out / "fid.png", checks, {s["stroke_type"]: s["fid_real_vs_real"] for s in summary},
                    "FID of written strokes")
    mean_acc = float(np.mean([s["accuracy_final"] for s in summary]))
    mean_dir = float(np.nanmean([s["human_direction_final"] for s in summary]))
    findings = {"summary": summary, "mean_accuracy_final": mean_acc, "mean_human_direction_final": mean_dir,
                "judge_accuracy_real": bench.judge_accuracy(), "wall_seconds": wall, "config": cfg.settings()}
    writer = f"`{cfg.writer}`" + (f" ({cfg.arm}, closed-form IK)" if cfg.writer == "arm" else "")
    lines = [
        "# Paper 002: LSTM closed-loop writer, six basic strokes", "",
        f"Writer: {writer}; loop camera: `{cfg.loop_view}`; seed {cfg.seed}; {cfg.epochs} epochs per type, "
        f"batch N = {cfg.N}; wall time {wall:.0f} s.",
        f"Real strokes: {cfg.per_type} per type, 3/4 for D, 1/4 held out for FID. The FID judge "
        f"(stroke-type classifier, seed {cfg.judge_seed}) classifies {100 * bench.judge_accuracy():.1f}% "
        "of held-out real strokes correctly.", "",
        f"FID: {cfg.n_eval} written vs {cfg.n_eval} held-out real strokes of the type, in the judge's feature "
        "space (`fid_real_vs_real`: the floor).  `accuracy_final`: fraction of final strokes classified as "
        "their type (chance 1/6); `empty_final`: fraction with no ink at all (every point lifted).  "
        "`human_direction_final`: fraction of final strokes whose first pen-down "
        "point lies nearer the human start point (the mean start of the type's KanjiVG strokes, in the "
        "normalised frame) than their last one does, i.e. written in the human direction; paper 002 "
        "reports this only in words (\"some\").  For a straight 2-loop stroke chance is 1/2.", "",
        summary_markdown(summary), "",
        f"Mean accuracy of the final strokes: {100 * mean_acc:.1f}% (chance 16.7%); mean fraction written "
        f"in the human direction: {100 * mean_dir:.1f}%.", "",
        "![loops](loops.png)", "", "![stages](stages.png)", "", "![discriminator](discriminator.png)", "",
        "![final samples](final_samples.png)", "", "![fid](fid.png)", "",
        "Notes: eqs. 11-12 print `sigmoid` where the GAN loss has `log`, eqs. 13-14 a product of "
        "log-likelihoods where the text means the log of their product (a sum); eq. 4's covariance is read "
        "in paper units (std `sigma`), see `hitl/strokes_lstm.py`.  The loop image is the fixed board frame "
        "(`loop_view = frame`) so that the LSTM sees where the pen is; D sees W(.) of the stroke, as the real "
        "strokes are.", "", KVG_CREDIT, "",
    ]
    (out / "report.md").write_text("\n".join(lines))
    dump_json(out / "findings.json", findings)
    return findings


def run_study(cfg: StrokesLstmConfig) -> dict:
    t0 = time.time()
    bench = start_study(cfg)
    robot = make_robot(cfg.writer, cfg.arm)
    results = train_types(cfg.type_list, lambda name, bar: train_type(cfg, bench, name, robot, bar),
                          cfg.epochs * len(cfg.type_list), "paper 002 LSTM", cfg.progress, robot.close)
    return report(cfg, bench, results, time.time() - t0)


def _summary_lines(f: dict) -> list[str]:
    return [f"  {s['stroke_type']:26s} k={s['loops_k']} FID {s['fid_untrained']:8.1f} -> {s['fid_final']:7.1f} "
            f"(real {s['fid_real_vs_real']:5.1f})  accuracy {s['accuracy_final']:.2f}  "
            f"human direction {s['human_direction_final']:.2f}" for s in f["summary"]] + \
        [f"  mean accuracy {f['mean_accuracy_final']:.3f}, mean human direction {f['mean_human_direction_final']:.3f}"]


def main(argv=None):
    cli(argv, "python -m studies.strokes_lstm", __doc__, StrokesLstmConfig, "strokes_lstm", run_study, _summary_lines)


if __name__ == "__main__":
    main()

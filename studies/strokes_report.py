"""What the two strokes studies share: real strokes, the judge, the numbers and the figures.

* :class:`StrokeBench`: the six types' real strokes from KanjiVG (``sim.strokes``), split into a
  training part (the discriminators' ``X_real``, the judge's training set) and a held-out part
  (FID's reference), and the *judge*: a stroke-type classifier
  (``cached_classifier("stroke_type", ...)``, its own seed; DESIGN decision 8: never the
  learner's discriminator) whose penultimate features are FID's feature space.
* :meth:`StrokeBench.evaluate`: FID and KID of written strokes against the held-out real strokes
  of their type (equal counts), and the fraction the judge classifies as their target type.
* :func:`human_direction`: whether a written stroke runs the way people write it (its first
  pen-down point nearer the human start point than its last one), which paper 002 describes
  only in words (section 3.2, "some stroke's writing sequence was in accordance with human
  writing habits").
* figures (training stages, discriminator output, final samples, FID curves) and tables.
* :func:`start_study`, :func:`train_types` and :func:`cli`: the set-up, the loop over stroke
  types with its progress bar, and the command line, of both studies.
"""
from __future__ import annotations

import argparse
import json
import zlib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from sim.config import ConfigError, add_dataclass_args, from_mapping, load_file
from sim.classifier import GlyphClassifier, cached_classifier
from sim.strokes import STROKE_NAMES, StrokeSet, load_strokes, normalise_centreline, resolve_types
from sim.trajectory import clip_to_bounds
from studies.metrics import FeatureExtractor, fid, kid
from studies.report import grid, markdown_table, save_figure, write_csv

KVG_CREDIT = ("Real strokes: KanjiVG (https://kanjivg.tagaini.net), (c) Ulrich Apel, "
              "CC BY-SA 3.0, from the `kanjivg` package.")


def type_seed(seed: int, name: str) -> int:
    """A stroke type's own seed: the same for a type whether or not the others are run."""
    return int(seed) * 1000 + STROKE_NAMES.index(name)


@dataclass
class StrokeBench:
    data: StrokeSet  # all six types
    train: StrokeSet
    test: StrokeSet
    judge: GlyphClassifier
    features: FeatureExtractor
    human_starts: dict  # type -> mean human start point in the normalised frame [2]

    def real(self, name: str) -> np.ndarray:
        """``X_real`` for the discriminator of ``name`` (the training part)."""
        return self.train.of(name).images

    def mean_image(self, name: str) -> np.ndarray:
        """Eq. 16 of paper 002: the mean real image of the type, ``h_0``'s source."""
        return self.real(name).mean(0)

    def check_eval_size(self, n: int):
        small = min(len(self.test.of(t)) for t in self.data.names)
        if n > small or n < 2:
            raise ConfigError(f"n_eval={n} must lie in 2..{small} (held-out real strokes per type)")

    def evaluate(self, name: str, images: np.ndarray, seed: int = 0) -> dict:
        """FID and KID against ``len(images)`` held-out real strokes of ``name``; judge accuracy."""
        n = len(images)
        ref = self.test.of(name).images
        if n > len(ref):
            raise ValueError(f"{n} written strokes but only {len(ref)} held-out real ones of {name}")
        ref = ref[np.random.default_rng(seed).choice(len(ref), n, replace=False)] if n < len(ref) else ref
        fw, fr = self.features(images), self.features(ref)
        label = self.data.names.index(name)
        acc = float((self.judge.predict_proba(images).argmax(-1) == label).mean())
        empty = float((np.asarray(images).reshape(n, -1).max(1) <= 0).mean())  # no ink on the board
        return {"fid": fid(fw, fr), "kid": kid(fw, fr, subset_size=min(100, n)), "accuracy": acc, "empty": empty}

    def real_floor(self, name: str, n: int) -> float:
        """FID between n training and n held-out real strokes: what 'as real as real' scores."""
        a = self.train.of(name).images[:n]
        b = self.test.of(name).images[:n]
        return fid(self.features(a), self.features(b))

    def judge_accuracy(self) -> float:
        return float((self.judge.predict_proba(self.test.images).argmax(-1) == self.test.labels).mean())


def prepare(per_type: int = 800, seed: int = 0, judge_seed: int = 202, judge_epochs: int = 12,
            progress: bool = False) -> StrokeBench:
    """Real strokes of all six types (the judge always knows all six) and the judge."""
    data = load_strokes(None, per_type=per_type, seed=seed, progress=progress)
    train, test = data.split(0.25, seed=seed)
    judge = cached_classifier("stroke_type", train.images, train.labels, len(data.names), seed=judge_seed,
                              epochs=judge_epochs, progress=progress)
    starts = {}
    for name in data.names:
        s = data.of(name)
        starts[name] = s.starts.mean(0)
    return StrokeBench(data, train, test, judge, FeatureExtractor(judge), starts)


def human_direction(points: np.ndarray, human_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per stroke ``[B, n, 3]`` (written waypoints, raw or clipped): (in human direction, valid).

    The pen-down waypoints (pressure > 0 after clipping) are normalised into the frame the real
    centrelines live in (:func:`sim.strokes.normalise_centreline`: bounding box's longer side
    20 units, centred); the stroke runs the human way when its first pen-down point is nearer
    the type's mean human start point than its last pen-down point is.  A stroke with fewer than
    two distinct pen-down points has no direction (``valid`` False)."""
    pts = clip_to_bounds(np.asarray(points, np.float32))
    out = np.zeros(len(pts), bool)
    valid = np.zeros(len(pts), bool)
    for b, p in enumerate(pts):
        down = p[p[:, 2] > 0, :2]
        if len(down) < 2 or np.ptp(down, axis=0).max() < 1e-6:
            continue
        q = normalise_centreline(down[None])[0]
        valid[b] = True
        out[b] = np.linalg.norm(q[0] - human_start) < np.linalg.norm(q[-1] - human_start)
    return out, valid


def direction_fraction(points: np.ndarray, human_start: np.ndarray) -> float:
    ok, valid = human_direction(points, human_start)
    return float(ok[valid].mean()) if valid.any() else float("nan")


# --------------------------------------------------------------------------- configuration


def load_config(cls, args, section: str):
    """Defaults < config file (its ``[section]`` table, or its top level) < command line."""
    mapping: dict = {}
    path = getattr(args, "config", None)
    if path:
        data = load_file(path)
        if isinstance(data.get(section), dict):
            data = data[section]
        mapping.update(data)
    for f in fields(cls):
        v = getattr(args, f.name, None)
        if v is not None:
            mapping[f.name] = v
    return from_mapping(cls, mapping)


def parse_types(spec: str) -> tuple[str, ...]:
    """``"all"`` or a comma-separated list of stroke-type names (validated)."""
    return resolve_types(None if spec.strip().lower() == "all" else spec)


def stable_hash(*parts) -> int:
    return zlib.crc32("/".join(map(str, parts)).encode())


# --------------------------------------------------------------------------- figures and tables


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_panels(path: Path, panels: dict[str, np.ndarray], title: str, ncols: int = 2,
                row_labels: list[str] | None = None) -> Path:
    """Labelled mosaics (name -> ``[rows, cols, 28, 28]``), optional labels on the rows."""
    plt = _plt()
    n = len(panels)
    nrows = int(np.ceil(n / ncols))
    first = next(iter(panels.values()))
    aspect = first.shape[0] / first.shape[1]
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 4.6 * nrows * aspect + 0.6), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (name, imgs) in zip(axes.flat, panels.items()):
        ax.imshow(grid(imgs), cmap="gray", vmin=0, vmax=255)
        ax.set_title(name.replace("_", " "), fontsize=9)
        if row_labels:
            for r, lab in enumerate(row_labels[: imgs.shape[0]]):
                ax.text(-2, 1 + r * 29 + 14, lab, ha="right", va="center", fontsize=7)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return save_figure(fig, path)


def pad_columns(imgs: np.ndarray, cols: int, fill: float = 0.16) -> np.ndarray:
    """``[rows, c, 28, 28]`` -> ``[rows, cols, 28, 28]``, grey cells on the right (no image)."""
    r, c = imgs.shape[:2]
    if c >= cols:
        return imgs
    return np.concatenate([imgs, np.full((r, cols - c) + imgs.shape[2:], fill, imgs.dtype)], 1)


def smooth(y, w: int = 25) -> np.ndarray:
    y = np.asarray(y, float)
    if len(y) < 2 or w <= 1:
        return y
    w = min(w, len(y))
    c = np.cumsum(np.insert(y, 0, 0.0))
    head = c[1:w] / np.arange(1, w)
    return np.concatenate([head, (c[w:] - c[:-w]) / w])


def save_discriminator_curves(path: Path, history: dict[str, dict[str, list]], title: str,
                              loss_name: str) -> Path:
    """Two panels: D's loss and D's mean output on real and written strokes, over training."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for name, h in history.items():
        it = np.asarray(h["iteration"])
        a.plot(it, smooth(h["d_loss"]), label=name.replace("_", " "))
        line, = b.plot(it, smooth(h["d_fake"]), label=f"{name.replace('_', ' ')}: D(written)")
        b.plot(it, smooth(h["d_real"]), ls=":", color=line.get_color())
    a.axhline(-2 * np.log(0.5), color="k", lw=0.6, ls="--")
    a.set_title(f"{loss_name} (dashed: 2 ln 2, D at chance)", fontsize=9)
    b.set_title("mean D output: written (solid), real (dotted)", fontsize=9)
    for ax in (a, b):
        ax.set_xlabel("epoch (g-step + d-step)")
        ax.grid(alpha=0.3)
    a.legend(fontsize=7)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def save_fid_curves(path: Path, checkpoints: dict[str, list[dict]], floors: dict[str, float], title: str) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, rows in checkpoints.items():
        line, = ax.plot([r["iteration"] for r in rows], [r["fid"] for r in rows], marker="o", ms=3,
                        label=name.replace("_", " "))
        ax.axhline(floors[name], color=line.get_color(), lw=0.7, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("FID vs held-out real strokes")
    ax.set_title(title + " (dotted: real vs real)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def stage_points(epochs: int, checkpoints: int) -> list[int]:
    """Iterations at which the written strokes are evaluated: 0 and ``checkpoints`` even steps."""
    return sorted({0, *[int(round(epochs * (i + 1) / checkpoints)) for i in range(checkpoints)]})


def stages(epochs: int, checkpoints: int) -> dict[str, int]:
    """Early, middle and final stage (papers' Figs. 4 and 6): the first checkpoint after the
    start, the one nearest half-way, the last."""
    pts = [p for p in stage_points(epochs, checkpoints) if p > 0]
    if not pts:
        return {"early": 0, "middle": 0, "final": 0}
    mid = min(pts, key=lambda p: abs(p - epochs / 2))
    return {"early": pts[0], "middle": mid, "final": pts[-1]}


def write_tables(out: Path, summary: list[dict], checkpoints: dict[str, list[dict]],
                 history: dict[str, dict[str, list]]) -> None:
    cols = list(summary[0])
    write_csv(out / "summary.csv", cols, [[r[c] for c in cols] for r in summary])
    keys = ["iteration", "fid", "kid", "accuracy", "empty", "direction"]
    rows = [[name] + [r[k] for k in keys] for name, rs in checkpoints.items() for r in rs]
    write_csv(out / "checkpoints.csv", ["stroke_type"] + keys, rows)
    hrows = []
    for name, h in history.items():
        keys = [k for k in h if k != "iteration"]
        for i, it in enumerate(h["iteration"]):
            hrows.append([name, it] + [h[k][i] for k in keys])
    if hrows:
        keys = [k for k in next(iter(history.values())) if k != "iteration"]
        write_csv(out / "history.csv", ["stroke_type", "iteration"] + keys, hrows)


def summary_markdown(summary: list[dict], digits: int = 2) -> str:
    cols = list(summary[0])
    return markdown_table(cols, [[r[c] for c in cols] for r in summary], digits=digits)


def dump_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else float(o)))


def train_types(types, train_one, total_epochs: int, desc: str, progress: bool, close) -> list[dict]:
    """``train_one(name, bar)`` for every stroke type in order under one progress bar (epochs);
    ``close()`` (the writer) runs whatever happens."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_epochs, desc=desc, unit="epoch")
    try:
        results = []
        for name in types:
            if bar is not None:
                bar.set_postfix_str(name)
            results.append(train_one(name, bar))
        return results
    finally:
        if bar is not None:
            bar.close()
        close()


def cli(argv, prog: str, doc: str, cls, section: str, run_study, summary_lines) -> dict:
    """The strokes studies' command line: ``--config`` (top-level keys or a ``[section]`` table)
    and every field of ``cls``; bad values end in the parser's error naming them.  Prints where
    the report is and ``summary_lines(findings)``."""
    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    ap.add_argument("--config", help=f"TOML/JSON file (top-level keys or a [{section}] table)")
    add_dataclass_args(ap, cls)
    args = ap.parse_args(argv)
    try:
        cfg = load_config(cls, args, section)
        f = run_study(cfg)
    except ConfigError as exc:
        ap.error(str(exc))
    print(f"report: {Path(cfg.out) / 'report.md'}  ({f['wall_seconds']:.0f} s)")
    for line in summary_lines(f):
        print(line)
    return f


def start_study(cfg) -> StrokeBench:
    """What both studies do first: their thread count, the output folder with ``config.json``,
    and the bench of real strokes and the judge (checked against ``n_eval``)."""
    import torch

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    dump_json(out / "config.json", cfg.settings())
    bench = prepare(cfg.per_type, seed=cfg.data_seed, judge_seed=cfg.judge_seed, progress=cfg.progress)
    bench.check_eval_size(cfg.n_eval)
    return bench

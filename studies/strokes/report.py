"""The strokes studies' outputs: the summary, the tables, the figures and ``report.md``.

* :func:`scores`: the summary columns both studies report for a type (FID untrained / early /
  middle / final and its real-vs-real floor, KID, judge accuracy, empty strokes, D's outputs,
  the writing direction);
* :func:`write_tables`: ``summary.csv``, ``checkpoints.csv``, ``history.csv``;
* :func:`save_common_figures`: ``stages.png``, ``discriminator.png``, ``final_samples.png``,
  ``fid.png`` (each study names them after its paper's figures, :class:`FigureTitles`);
* :func:`findings` and :func:`write_report`: ``findings.json`` and ``report.md``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studies.report import grid, markdown_table, save_figure, write_csv
from studies.strokes.bench import StrokeBench

KVG_CREDIT = ("Real strokes: KanjiVG (https://kanjivg.tagaini.net), (c) Ulrich Apel, "
              "CC BY-SA 3.0, from the `kanjivg` package.")
STAGES = ("early", "middle", "final")


def scores(cfg, bench: StrokeBench, r: dict, direction: str) -> dict:
    """One type's summary columns from ``fid_untrained`` to ``d_real_final``, then the final
    strokes' fraction in the human direction under the name ``direction``."""
    st, hist = r["stage_at"], r["history"]
    at = {c["iteration"]: c for c in r["checkpoints"]}
    final = at[st["final"]]
    tail = max(1, len(hist["d_fake"]) // 20)  # D's outputs: the mean over the last 5% of epochs
    return {
        "fid_untrained": at[0]["fid"], "fid_early": at[st["early"]]["fid"], "fid_middle": at[st["middle"]]["fid"],
        "fid_final": final["fid"], "fid_real_vs_real": bench.real_floor(r["name"], cfg.n_eval),
        "kid_final": final["kid"], "accuracy_final": final["accuracy"], "empty_final": final["empty"],
        "d_written_final": float(np.mean(hist["d_fake"][-tail:])),
        "d_real_final": float(np.mean(hist["d_real"][-tail:])),
        direction: final["direction"],
    }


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


@dataclass(frozen=True)
class FigureTitles:
    """A study's titles of the figures both studies draw (after its paper's figures)."""

    stages: str
    discriminator: str
    d_loss: str  # the name of D's loss on the axis, e.g. "D loss (eq. 6)"
    final_samples: str


def save_common_figures(out: Path, bench: StrokeBench, results: list[dict], summary: list[dict],
                        titles: FigureTitles) -> None:
    """The tables, ``stages.png`` (nine strokes per stage), ``discriminator.png``,
    ``final_samples.png`` (ten real strokes above ten final ones) and ``fid.png``."""
    checks = {r["name"]: r["checkpoints"] for r in results}
    hist = {r["name"]: r["history"] for r in results}
    write_tables(out, summary, checks, hist)
    save_panels(out / "stages.png", {r["name"]: np.stack([r["stages"][s].images[:9, 0] for s in STAGES])
                                     for r in results}, titles.stages)
    save_discriminator_curves(out / "discriminator.png", hist, titles.discriminator, titles.d_loss)
    panels = {r["name"]: np.stack([bench.test.of(r["name"]).images[:10, 0], r["final"].images[:10, 0]])
              for r in results}
    save_panels(out / "final_samples.png", panels, titles.final_samples)
    save_fid_curves(out / "fid.png", checks, {s["stroke_type"]: s["fid_real_vs_real"] for s in summary},
                    "FID of written strokes")


def mean_accuracy(summary: list[dict]) -> float:
    return float(np.mean([s["accuracy_final"] for s in summary]))


def findings(cfg, bench: StrokeBench, summary: list[dict], wall: float, **extra) -> dict:
    """What ``findings.json`` holds: the summary, the mean final accuracy, ``extra``, the judge's
    accuracy on real strokes, the wall time and the settings."""
    return {"summary": summary, "mean_accuracy_final": mean_accuracy(summary), **extra,
            "judge_accuracy_real": bench.judge_accuracy(), "wall_seconds": wall, "config": cfg.settings()}


def write_report(out: Path, found: dict, head: list[str], closing: str, figures: list[str], notes: str) -> dict:
    """``report.md`` (``head``, the summary table, ``closing``, the ``figures`` by file stem,
    ``notes``, KanjiVG's credit) and ``findings.json``; returns ``found``."""
    lines = head + [summary_markdown(found["summary"]), "", closing, ""]
    for stem in figures:
        lines += [f"![{stem.replace('_', ' ')}]({stem}.png)", ""]
    lines += [notes, "", KVG_CREDIT, ""]
    (out / "report.md").write_text("\n".join(lines))
    dump_json(out / "findings.json", found)
    return found

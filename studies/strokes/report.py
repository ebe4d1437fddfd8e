"""The strokes studies' outputs: the summary, the tables, the figures and ``report.md``.

* :func:`scores`: the summary columns both studies report for a type: the kept generator
  (chosen epoch) and its held-out scores (FID and its real-vs-real floor, KID, judge accuracy,
  empty strokes, variety, thickness, writing direction), FID at the start (untrained, or cloned
  from the demonstrations with ``imitation``) and at the last epoch,
  D's outputs;
* :func:`goals` and :func:`selection_table`: the goals per type, and what model
  selection gains over the last epoch's generator;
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
from studies.strokes.bench import FLOOR_DRAWS, StrokeBench
from studies.strokes.config import per_type_exceptions

KVG_CREDIT = ("Real strokes: KanjiVG (https://kanjivg.tagaini.net), (c) Ulrich Apel, "
              "CC BY-SA 3.0, from the `kanjivg` package.")
STAGES = ("early", "middle", "final")
# the goals: FID at most 3x the floor, variety and thickness variation at least 0.7 of the
# real strokes' (ours: the issue asks for thickness "that varies along a stroke where the real ones
# do", which we read as 0.7 of the real variation, profile correlation at least 0.5), direction 0.9
GOALS = {"fid_over_floor": 3.0, "variety": 0.7, "thickness_ratio": 0.7, "thickness_r": 0.5, "direction": 0.9}

COLUMNS = (
    "Every score is of the *kept* generator (`chosen_epoch`, `chosen_generator`: G or its moving average "
    "EMA, `chosen_temperature`: the sampling temperature it writes at, 1 as trained), chosen by the "
    "lowest FID against the real strokes `select_reference` names (`validation`: the validation split's; "
    "`train+validation`: the training and validation strokes together; never the held-out ones) among the"
    " candidates (checkpoint, generator, temperature) whose selection strokes are at least "
    "`select_variety` as varied as those real ones (the lowest of all when none is; the last epoch's at "
    "temperature 1 with `select = final`); the held-out real strokes below decide nothing.  `fid`: FID of"
    " `n_eval` written against as many held-out real strokes of the type in the judge's feature space "
    "(lower is better; `fid_start`, before the first adversarial step (untrained, or after behaviour "
    "cloning with `imitation` > 0, whose loss over its first and last tenth of steps is "
    "`imitation_loss_first` / `imitation_loss_last`), and `fid_last_epoch` beside it); "
    f"`fid_real_vs_real`: real against real, the floor (the mean FID of {FLOOR_DRAWS} fixed sets of as many "
    "training strokes against the same held-out ones; one set's is a noisy estimate); `fid_over_floor` "
    "their ratio; `fid_mean_of_draws`: the mean FID of `kept_draws` sets of `n_eval` strokes the kept "
    "generator writes after training (the first set is `fid`'s own), `mean_over_floor` over the floor and"
    " `draws_min_over_floor` / `draws_max_over_floor` the range of the sets' (one set's FID is as noisy "
    "as one set's floor); `fid_rewritten`: training real strokes rewritten through the learner's own "
    "actions (resampled at its points by equal arc length, moved to what it can write) against the same "
    "held-out strokes (the mean over the floor's sets): what copying real strokes through those actions "
    "scores (`rewritten_over_floor` over the real floor; a learner that places its points better, e.g. on"
    " a stroke's corners, can go below it).  `accuracy`: fraction the judge classifies as their type; "
    "`empty`: fraction with no ink.  `variety`: mean pairwise distance of the written strokes in the "
    "judge's feature space over that of as many held-out real strokes (real strokes ~1, one stroke for "
    "every noise 0); `distinct_of_64`: pixel-distinct images among 64 (paper 001's claim).  "
    "`thickness_ratio`: how much the brush width varies along a stroke (mean coefficient of variation of "
    "the footprint radius along the pen-down path) over the real strokes'; `thickness_r`: correlation of "
    "the mean width profile along the stroke with the real strokes' (1: thick and thin in the same "
    "places).  `direction`: fraction written in KanjiVG's point order (nearer its five nearest human "
    "strokes of the type forwards than reversed; real strokes 1.0, reversed 0.0).  "
    "`d_written_final`/`d_real_final`: D's mean output over the last 5% of epochs.")


def cloning_exceptions(cfg) -> str:
    """`` (the long_left_falling 2000)``: the study's types whose cloning steps differ from ``imitation``."""
    own = per_type_exceptions(cfg.type_list, cfg.imitation_for, cfg.imitation)
    return f" ({'; '.join(own)})" if own else ""


def lever_line(cfg) -> str:
    """The report's line on the levers of ours and the model selection."""
    search = (f"each demonstration the best of a pool of {cfg.imitation_pool} draws, reverse weight "
              f"{cfg.imitation_reverse:g}" if cfg.imitation_pool else f"best of {cfg.imitation_samples}")
    return (f"Levers (0 = the paper): minibatch discrimination kernels {cfg.minibatch_kernels}, entropy reward "
            f"{cfg.diversity:g}, start reward {cfg.direction:g}, EMA decay {cfg.ema:g}; behaviour cloning "
            f"{cfg.imitation} steps{cloning_exceptions(cfg)} ({search}, learning rate {cfg.imitation_lr:g} "
            f"{cfg.imitation_schedule}, weight in every g-step {cfg.imitation_weight:g}), "
            f"D pre-trained {cfg.d_pretrain} d-steps, KL to the cloned G {cfg.kl_to_start:g}; "
            f"baseline `{cfg.baseline}`; "
            f"kept generator: `select = {cfg.select}` (`select_reference = {cfg.select_reference}`, `val_strokes = "
            f"{cfg.val_strokes}`, `select_variety = {cfg.select_variety:g}`, `val_draws = {cfg.val_draws}`, sampling "
            f"temperatures {', '.join(f'{t:g}' for t in cfg.temperature_list)}).")


def kept_row(r: dict) -> dict:
    """The checkpoint row of a type's kept generator (``r``: :func:`~studies.strokes.training.train_stroke_type`'s)."""
    c = r["chosen"]
    return next(x for x in r["checkpoints"] if x["iteration"] == c["iteration"] and x["generator"] == c["generator"]
                and x["temperature"] == c["temperature"])


def as_trained(rows: list[dict]) -> list[dict]:
    """The checkpoint rows at temperature 1 (the policy as trained: what the curves and the
    last epoch's scores show)."""
    return [x for x in rows if x["temperature"] == 1.0]


def scores(cfg, bench: StrokeBench, r: dict, rewritten_fid: float | None = None) -> dict:
    """One type's summary columns: the kept generator (``chosen_epoch``, ``chosen_generator``)
    and its held-out scores, with FID at the start (before the first adversarial step) and at
    the last epoch beside them; D's outputs
    at the end of training.  ``rewritten_fid``: the FID real strokes score when rewritten through
    the learner's actions (:meth:`StrokeBench.rewritten_fid`), given beside the real floor."""
    hist = r["history"]
    rows = as_trained(r["checkpoints"])
    c = r["chosen"]
    kept = kept_row(r)
    last = max(x["iteration"] for x in rows)
    final = next(x for x in rows if x["iteration"] == last and x["generator"] == c["generator"])
    floor = bench.real_floor(r["name"], cfg.n_eval)
    m = bench.measure(r["name"], r["kept"], r["reference"])
    tail = max(1, len(hist["d_fake"]) // 20)  # D's outputs: the mean over the last 5% of epochs
    return {
        "chosen_epoch": c["iteration"], "chosen_generator": c["generator"], "chosen_temperature": c["temperature"],
        "fid_start": rows[0]["fid"], "fid_last_epoch": final["fid"], "fid": kept["fid"],
        **({} if not r.get("imitation") else {"imitation_loss_first": r["imitation"]["loss_first"],
                                              "imitation_loss_last": r["imitation"]["loss_last"]}),
        "fid_real_vs_real": floor, "fid_over_floor": kept["fid"] / floor,
        **({} if not r.get("kept_fids") else draw_columns(r["kept_fids"], floor)),
        **({} if rewritten_fid is None else {"fid_rewritten": rewritten_fid,
                                            "rewritten_over_floor": rewritten_fid / floor}),
        "kid": m["kid"],
        "accuracy": kept["accuracy"], "empty": kept["empty"],
        "variety": m["variety"], "distinct_of_64": m["distinct_of_64"],
        "thickness_ratio": m["thickness_ratio"], "thickness_r": m["thickness_r"], "direction": m["direction"],
        "d_written_final": float(np.mean(hist["d_fake"][-tail:])),
        "d_real_final": float(np.mean(hist["d_real"][-tail:])),
    }


def draw_columns(fids: list[float], floor: float) -> dict:
    """The kept generator's sets of strokes (``kept_draws``): their mean FID, it over the floor
    and the range of the sets' over the floor."""
    mean = float(np.mean(fids))
    return {"fid_mean_of_draws": mean, "mean_over_floor": mean / floor,
            "draws_min_over_floor": min(fids) / floor, "draws_max_over_floor": max(fids) / floor}


def goals(summary: list[dict], direction: bool) -> dict:
    """Issue 20's goals per type (:data:`GOALS`), judged from the measured summary: FID within
    3x the real-vs-real floor, variety at least 0.7 of the real strokes', thickness varying along
    the stroke like the real strokes' (ratio and profile correlation), and (``direction``) at
    least 0.9 written in KanjiVG's point order.  A NaN fails."""
    out = {}
    for s in summary:
        g = {"fid_over_floor": bool(s["fid_over_floor"] <= GOALS["fid_over_floor"]),
             "variety": bool(s["variety"] >= GOALS["variety"]),
             "thickness": bool(s["thickness_ratio"] >= GOALS["thickness_ratio"]
                               and s["thickness_r"] >= GOALS["thickness_r"])}
        if direction:
            g["direction"] = bool(s["direction"] >= GOALS["direction"])
        out[s["stroke_type"]] = g
    return out


def goals_markdown(summary: list[dict], met: dict) -> str:
    keys = list(next(iter(met.values())))

    def cell(s, k):
        v = f"{s['thickness_ratio']:.2f} / {s['thickness_r']:.2f}" if k == "thickness" else f"{s[k]:.2f}"
        return f"{v} {'yes' if met[s['stroke_type']][k] else '**no**'}"

    heads = {"fid_over_floor": "FID / floor (<= 3)", "variety": "variety (>= 0.7)",
             "thickness": "thickness ratio / r (>= 0.7 / 0.5)", "direction": "direction (>= 0.9)"}
    return markdown_table(["stroke type"] + [heads[k] for k in keys], [[s["stroke_type"]] + [cell(s, k) for k in keys]
                                                                       for s in summary])


def selection_table(results: list[dict]) -> list[dict]:
    """What the kept generator gains, per type, from the same run's checkpoints: held-out FID of
    G and of its moving average (sampled as trained, temperature 1) at the last epoch and at
    their checkpoint of lowest validation FID (variety aside), and of the kept one (at its
    temperature)."""
    out = []
    for r in results:
        row = {"stroke_type": r["name"]}
        rows = as_trained(r["checkpoints"])
        last = max(x["iteration"] for x in rows)
        for label in dict.fromkeys(x["generator"] for x in rows):
            mine = [x for x in rows if x["generator"] == label]
            best = min(mine, key=lambda x: x["val_fid"])  # the first of the lowest
            row[f"{label}_last"] = next(x["fid"] for x in mine if x["iteration"] == last)
            row[f"{label}_best_val"] = best["fid"]
            row[f"{label}_best_val_epoch"] = best["iteration"]
        row["kept"] = kept_row(r)["fid"]
        out.append(row)
    return out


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


def save_fid_curves(path: Path, results: list[dict], floors: dict[str, float], title: str) -> Path:
    """FID over training per type, sampled as trained (temperature 1): held out (left; G solid,
    its moving average dashed, the real-vs-real floor dotted, the kept generator starred, at its
    temperature) and validation (right: what model selection reads)."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.4))
    for r in results:
        name = r["name"]
        color = None
        for label in dict.fromkeys(x["generator"] for x in r["checkpoints"]):
            rows = [x for x in as_trained(r["checkpoints"]) if x["generator"] == label]
            ls = "-" if label == "G" else "--"
            tag = name.replace("_", " ") + ("" if label == "G" else f" ({label})")
            line, = a.plot([x["iteration"] for x in rows], [x["fid"] for x in rows], ls=ls, marker="o", ms=2,
                           color=color, label=tag)
            color = line.get_color()
            b.plot([x["iteration"] for x in rows], [x["val_fid"] for x in rows], ls=ls, marker="o", ms=2, color=color)
        a.axhline(floors[name], color=color, lw=0.7, ls=":")
        c = r["chosen"]
        a.plot([c["iteration"]], [kept_row(r)["fid"]], marker="*", ms=13, color=color, mec="k", ls="none")
        b.plot([c["iteration"]], [c["val_fid"]], marker="*", ms=13, color=color, mec="k", ls="none")
    for ax, t in ((a, "held-out FID (dotted: real vs real; star: kept)"),
                  (b, "validation FID (model selection; star: kept)")):
        ax.set_yscale("log")
        ax.set_xlabel("epoch")
        ax.set_title(t, fontsize=9)
        ax.grid(alpha=0.3, which="both")
    a.legend(fontsize=6)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def write_tables(out: Path, summary: list[dict], checkpoints: dict[str, list[dict]],
                 history: dict[str, dict[str, list]]) -> None:
    cols = list(summary[0])
    write_csv(out / "summary.csv", cols, [[r[c] for c in cols] for r in summary])
    keys = list(next(iter(checkpoints.values()))[0])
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
    panels = {r["name"]: np.stack([bench.test.of(r["name"]).images[:10, 0], r["kept"].images[:10, 0]])
              for r in results}
    save_panels(out / "final_samples.png", panels, titles.final_samples)
    save_fid_curves(out / "fid.png", results, {s["stroke_type"]: s["fid_real_vs_real"] for s in summary},
                    "FID of written strokes over training")


def mean_accuracy(summary: list[dict]) -> float:
    return float(np.mean([s["accuracy"] for s in summary]))


def findings(cfg, bench: StrokeBench, summary: list[dict], results: list[dict], wall: float, cpu: float,
             direction_goal: bool) -> dict:
    """What ``findings.json`` holds: the summary, the goals per type, what selection gains
    (:func:`selection_table`), the mean accuracy, the judge's accuracy on real strokes, the wall
    and CPU time and the settings."""
    return {"summary": summary, "goals": goals(summary, direction_goal), "selection": selection_table(results),
            "mean_accuracy": mean_accuracy(summary), "judge_accuracy_real": bench.judge_accuracy(),
            "wall_seconds": wall, "cpu_seconds": cpu, "config": cfg.settings()}


def write_report(out: Path, found: dict, head: list[str], closing: str, figures: list[str], notes: str) -> dict:
    """``report.md`` (``head``, the summary table, ``closing``, the ``figures`` by file stem,
    ``notes``, KanjiVG's credit) and ``findings.json``; returns ``found``."""
    lines = head + [summary_markdown(found["summary"]), "", closing, "",
                    "The goals per type (measured above):", "",
                    goals_markdown(found["summary"], found["goals"]), "",
                    "What model selection gains: held-out FID of G (and of its moving average, EMA) sampled as "
                    "trained (temperature 1) at the last epoch and at the checkpoint of lowest validation FID (its "
                    "epoch; variety aside), and of the generator kept (lowest validation FID among the varied "
                    "enough, at its temperature):", "",
                    markdown_table(list(found["selection"][0]), [list(r.values()) for r in found["selection"]],
                                   digits=1), ""]
    for stem in figures:
        lines += [f"![{stem.replace('_', ' ')}]({stem}.png)", ""]
    lines += [notes, "", KVG_CREDIT, ""]
    (out / "report.md").write_text("\n".join(lines))
    dump_json(out / "findings.json", found)
    return found


# the per-type columns the results page and the README's block show (the full summary is in findings.json)
RESULT_COLUMNS = (("stroke_type", "type"), ("fid", "FID"), ("fid_real_vs_real", "floor"),
                  ("fid_over_floor", "FID / floor"), ("mean_over_floor", "mean of sets / floor"),
                  ("draws_min_over_floor", "sets' min"), ("draws_max_over_floor", "sets' max"),
                  ("rewritten_over_floor", "copy / floor"), ("accuracy", "judge reads its type"),
                  ("variety", "variety"), ("direction", "KanjiVG's order"))


def results_table(summary: list[dict]) -> str:
    cols = [(k, h) for k, h in RESULT_COLUMNS if any(k in s for s in summary)]
    return markdown_table([h for _, h in cols], [[s.get(k, float("nan")) for k, _ in cols] for s in summary])


def geometric_mean_line(summary: list[dict]) -> str:
    parts = []
    for key, what in (("fid_over_floor", "one set"), ("mean_over_floor", "the mean of sets")):
        vals = [s[key] for s in summary if key in s]
        if vals:
            within = sum(v <= GOALS["fid_over_floor"] for v in vals)
            parts.append(f"on {what}: geometric mean of FID over the floor {float(np.exp(np.mean(np.log(vals)))):.2f}, "
                         f"within {GOALS['fid_over_floor']:g}x for {within} of {len(vals)} types")
    return "Kept generators, " + "; ".join(parts) + "."


def results_study(name: str, title: str):
    """A strokes study's page and block in ``results/`` (:mod:`studies.results`)."""
    from studies.provenance import Study

    def page(data):
        f = data["findings"]
        cfg = f.get("config", {})
        return "\n\n".join([
            f"Seed {cfg.get('seed', '?')}, stroke types {', '.join(s['stroke_type'] for s in f['summary'])}. "
            "Every score is of the generator model selection kept on the validation split; FID is against the "
            "held-out real strokes, over the real-against-real floor (docs/strokes.md says what each column "
            "measures).",
            "## Per type", results_table(f["summary"]), geometric_mean_line(f["summary"]),
            "## The goals per type", goals_markdown(f["summary"], f["goals"]),
            "## What model selection gains",
            markdown_table(list(f["selection"][0]), [list(r.values()) for r in f["selection"]], digits=1),
            f"Mean judge accuracy of the kept strokes {f['mean_accuracy']:.3f}. {KVG_CREDIT}"]) + "\n"

    def blocks(data):
        f = data["findings"]
        return {"summary": results_table(f["summary"]) + "\n\n" + geometric_mean_line(f["summary"])}

    return Study(name, title, page, blocks, figure="final_samples.png")

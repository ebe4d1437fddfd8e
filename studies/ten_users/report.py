"""The study's report: CSV tables, PNG figures, ``report.md``, ``report.html`` (the same document,
self-contained: every figure inline) and ``findings.json``, all written from an
:class:`~studies.ten_users.evaluate.Evaluation` (and the run's cost, ``studies.ten_users.cost``)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hitl.config import HitlConfig
from hitl.runs import NOPREF, run_name
from sim.progress import NoPhase, Phase
from studies.report import Report, curves_figure, grid_figure, heatmap_figure, save_figure, write_csv
from studies.ten_users.cost import GROUPS_BESIDES, human_bytes, named_parts, training_cpu_seconds
from studies.ten_users.config import StudyConfig
from studies.ten_users.evaluate import GRADES, D_ONLY, Evaluation


def findings_of(ev: Evaluation, meta: dict) -> dict:
    """The study's findings (``findings.json``)."""
    return {
        "nopref_smallest_fid_numerals": ev.nopref_best, "numerals": len(ev.nums),
        "inter_user_fid": ev.inter_mean, "intra_user_fid": ev.intra_mean, "divergence_ratio": ev.divergence_ratio,
        "permutation": ev.perm, "win_rate_vs_nopref": ev.win_nopref, "win_matrix": ev.win_matrix.tolist(),
        "survey": ev.grades, "h_accuracy": ev.h_acc,
        "h_accuracy_decided": ev.h_acc_decided, "h_accuracy_human": ev.h_acc_human,
        "table3": {f"{u}/{d}": v for (u, d), v in ev.t3.items()},
        "query_efficiency": ev.efficiency, "answers": meta["answers"],
        **rulers_of(ev),
    }


def rulers_of(ev: Evaluation) -> dict:
    """The rulers in ``findings.json``: per user (and the D-only model) the mean and the
    worst run of the independent reader's readability and of the variety against the D-only run."""
    if not ev.readability:
        return {}
    return {"readability": ev.per_user(ev.readability), "readability_min": ev.per_user(ev.readability, np.min),
            "reader_ceiling": {str(d): v for d, v in ev.reader_ceiling.items()},
            "variety_vs_nopref": ev.per_user(ev.variety), "variety_vs_nopref_min": ev.per_user(ev.variety, np.min),
            "runs_below_half_variety": sum(1 for (u, _, _), v in ev.variety.items() if u != NOPREF and v < 0.5),
            "nopref_variety_vs_mnist": {str(d): v for d, v in ev.nopref_variety_vs_mnist.items()},
            "fid_to_nopref": ev.to_nopref, "nopref_seed_fid": ev.nopref_seed_fid}


def ruler_rows(ev: Evaluation) -> list[list]:
    """``rulers.csv``: one row per run."""
    return [[run_name("" if u == NOPREF else u, d, s), u, d, s, ev.readability[(u, d, s)], ev.variety[(u, d, s)]]
            for (u, d, s) in ev.readability]


def write_tables(ev: Evaluation, out: Path) -> None:
    names = ev.names
    write_csv(out / "table3_fid.csv", ev.t3_headers, ev.t3_rows)
    write_csv(out / "kid.csv", ev.t3_headers, ev.kid_rows)
    write_csv(out / "divergence_matrix.csv", ["user", *names], [[u, *ev.inter_user[i]] for i, u in enumerate(names)])
    write_csv(out / "win_rates.csv", ["user (judge)", "vs without preference", *[f"vs {v}" for v in names]],
              [[u, ev.win_nopref[u], *ev.win_matrix[i]] for i, u in enumerate(names)])
    write_csv(out / "table2_survey.csv", ["participants", *GRADES], [[len(names), *ev.survey_counts.values()]])
    write_csv(out / "divergence_by_numeral.csv", ["numeral", "inter-user FID", "intra-user FID", "ratio"],
              ev.per_numeral)
    if ev.readability:
        write_csv(out / "rulers.csv",
                  ["run", "user", "numeral", "seed", "readability", "variety vs without preference"],
                  ruler_rows(ev))
    eff = ev.efficiency
    if eff:
        write_csv(out / "query_efficiency.csv", ["answers", "random", "active"],
                  list(zip(eff["answers"], eff["random"], eff["active"])))


def figure_names(ev: Evaluation, meta: dict) -> list[str]:
    """The figures :func:`write_figures` writes, in the report's order."""
    names = ["samples.png", *[f"samples/{u}.png" for u in ev.names + [NOPREF]]]
    names += ["divergence.png"] if len(ev.names) > 1 else []
    names += ["learning_curves.png"]
    names += ["preference_curve.png"] if any(c["h_accuracy"] for c in meta["curves"]) else []
    return names + (["query_efficiency.png"] if ev.efficiency else [])


def report_figures(ev: Evaluation, images: dict, meta: dict):
    """The report's figures, as ``(file name, matplotlib figure)`` in :func:`figure_names`' order."""
    names, nums, seed0 = ev.names, ev.nums, ev.seeds[0]
    figs = {}
    for u in names + [D_ONLY]:
        figs[u or NOPREF] = np.stack([images[run_name(u, d, seed0)][:16, 0] for d in nums])
    grid_axes = dict(row_labels=nums, row_name="numeral", col_name=f"16 samples (seed {seed0})")
    yield "samples.png", grid_figure(figs, "Final writing per user", ncols=4, **grid_axes)
    for u, fig in figs.items():
        yield f"samples/{u}.png", grid_figure({u: fig}, "final writing", ncols=1, **grid_axes)
    if len(names) > 1:
        yield "divergence.png", heatmap_figure(
            ev.inter_user, names, "FID between users' writing, mean over numerals (diagonal: between two seeds of "
            "one user)", xlabel="user (writing compared)", ylabel="user",
            colour_label="FID (features of the digit classifier)")
    curves = meta["curves"]
    it = list(range(len(curves[0]["d_fake"])))
    yield "learning_curves.png", curves_figure({
        "D(real), mean over groups": (it, np.mean([c["d_real"] for c in curves], 0)),
        "D(fake), mean over groups": (it, np.mean([c["d_fake"] for c in curves], 0)),
    }, "Discriminator output during training", "iteration i", "D(x), mean over the batch")
    h_curve = [c["h_accuracy"] for c in curves if c["h_accuracy"]]
    if h_curve:
        xs = [x for x, _ in h_curve[0]]
        ys = np.array([[y for _, y in c] for c in h_curve], np.float64)
        seen = np.isfinite(ys).sum(0)  # a round where no group had a decisive answer stays NaN
        mean_acc = np.where(seen > 0, np.nansum(ys, 0) / np.maximum(seen, 1), np.nan)
        yield "preference_curve.png", curves_figure({"H training accuracy (mean over groups)": (xs, mean_acc)},
                                                    "Preference network during training", "iteration i",
                                                    "accuracy on the minibatch")
    eff = ev.efficiency
    if eff:
        yield "query_efficiency.png", curves_figure(
            {"random pairs (paper)": (eff["answers"], eff["random"]),
             "active (ensemble disagreement)": (eff["answers"], eff["active"])},
            "H's held-out accuracy against answers", "answers", "accuracy on held-out pairs")


def write_figures(ev: Evaluation, images: dict, meta: dict, out: Path, phase: Phase | None = None) -> None:
    phase = phase or NoPhase()
    for name, fig in report_figures(ev, images, meta):
        phase.stage(f"figure {name}")
        save_figure(fig, out / name)
        phase.advance()


def _taste(user) -> str:
    """What a user wants, in words: an oracle's description and axes; a person's name only."""
    if hasattr(user, "summary") and hasattr(user, "description"):
        return user.summary().split(": ", 1)[1]
    return "a person at the terminal (their taste is in their answers)"


def cost_lines(cost: dict) -> list[str]:
    """The run's cost in words (CPU seconds by part, peak memory, disk)."""
    if not cost:
        return []
    cpu, mem, disk = cost.get("cpu_seconds", {}), cost.get("memory", {}), cost.get("disk", {})
    parts = cpu.get("training_by_part", {})
    train = training_cpu_seconds(parts)
    top = ", ".join(f"{k} {v:,.0f}" for k, v in named_parts(parts))
    besides = cpu.get("groups_besides_training")
    groups = "" if besides is None else f", {GROUPS_BESIDES} {besides:,.0f}"
    lines = [f"CPU: {train + (besides or 0.0) + cpu.get('evaluation', 0.0):,.0f} CPU-seconds of user time: training "
             f"{train:,.0f} ({top}){groups}, evaluation {cpu.get('evaluation', 0.0):,.0f}."]
    if "training" in cost.get("wall_seconds", {}):
        w = cost["wall_seconds"]
        lines.append(f"Wall time: training {w['training']:,.0f} s, evaluation {w.get('evaluation', 0.0):,.0f} s.")
    if mem:
        lines.append("Peak memory (resident): the largest training worker "
                     f"{human_bytes(mem['training_worker_peak_bytes'])}"
                     f" (the workers at once: at most {human_bytes(mem['training_at_once_bound_bytes'])}); the study's "
                     f"process {human_bytes(mem['study_process_peak_bytes'])}.")
    if disk:
        lines.append(f"Disk: {human_bytes(disk['study_folder_bytes'])} in the study folder, "
                     f"{human_bytes(disk['work_bytes'])} of it `work/` (checkpoints, training curves, raw writing; "
                     "safe to delete once the report is written, but a rerun then trains again).")
    return lines


def report_document(study: StudyConfig, cfg: HitlConfig, ev: Evaluation, meta: dict, out: Path, users=None,
                    cost: dict | None = None) -> Report:
    """The report, once, for ``report.md`` and ``report.html``."""
    names, nums, seeds, perm, eff = ev.names, ev.nums, ev.seeds, ev.perm, ev.efficiency
    win_nopref, grades, h_acc = ev.win_nopref, ev.grades, ev.h_acc
    doc = Report(out)
    doc.heading("Ten-user study (paper 000, section IV)", 1)
    doc.para(f"Users: {', '.join(names)}; numerals {nums}; seeds {seeds}; writer `{study.writer}`; "
             f"T={cfg.T}, H={cfg.H}, S={cfg.S}, K={cfg.K}, N={cfg.N}; {cfg.queries_per_run} answers per user and "
             f"numeral; FID on {ev.n} samples per set against {ev.n} MNIST digits (features of a digit classifier, "
             f"float64). Training: {sum(meta['seconds']):.0f} s of worker time.")
    if study.reward == "oracle":
        doc.para("**Upper-bound ablation (`--reward oracle`)**: G was rewarded by each oracle user's true "
                 "utility in place of the preference network H; H still learned from the answers.")
    if study.h_model == "descriptors":
        doc.para("**Descriptor H (`--h-model descriptors`)**: H was a Bradley-Terry model linear in the style "
                 "descriptors and their squares (`oracles.style.descriptors`), fitted to the answers, in place "
                 "of the paper's CNN: it reads what the oracles measure, and learns from the answers which way "
                 "and how much each user cares.")
    doc.heading("Findings")
    doc.bullets([
        f"The without-preference model has the smallest FID in {ev.nopref_best} of {len(nums)} numerals "
        f"(paper: 8 of 10).",
        (f"Mean inter-user FID {ev.inter_mean:.2f} against intra-user (two seeds) FID {ev.intra_mean:.2f}: ratio "
         f"{ev.divergence_ratio:.2f}" + (f"; permutation test p = {perm['p_value']:.4g} "
                                         f"({perm['permutations']} permutations, null mean ratio "
                                         f"{perm['null_mean']:.2f})." if perm else ".")
         if len(seeds) > 1 else
         f"Mean inter-user FID {ev.inter_mean:.2f}; the intra-user noise (and so the ratio) needs at least "
         f"two seeds (--seeds 0,1)."),
        f"Own-model win rate against the without-preference model: min {min(win_nopref.values()):.2f}, "
        f"mean {np.mean(list(win_nopref.values())):.2f} (per user below)."])
    if cost:
        doc.heading("What the run cost")
        doc.bullets(cost_lines(cost))
    doc.heading("Table 3: FID against MNIST (smallest per row in bold)")
    doc.table(ev.t3_headers, ev.t3_rows, bold_min=True)
    doc.para("KID beside it: `kid.csv`.")
    doc.heading("Table 2: satisfaction survey")
    doc.table(["participants", *GRADES], [[len(names), *ev.survey_counts.values()]])
    doc.para("Each oracle grades each numeral by the rule of `oracles.survey` and reports the median grade.")
    doc.table(["user", "grade", "own win rate vs without preference", "H held-out accuracy",
               "H on the pairs the user decides", "H on human digits (decided pairs)"],
              [[u, grades[u], win_nopref[u], h_acc[u], ev.h_acc_decided.get(u, float("nan")),
                ev.h_acc_human.get(u, float("nan"))] for u in names])
    if ev.readability:
        read, read_min = ev.per_user(ev.readability), ev.per_user(ev.readability, np.min)
        var, var_min = ev.per_user(ev.variety), ev.per_user(ev.variety, np.min)
        doc.heading("Does the writing stay a numeral, and varied?")
        doc.para("Readability: the fraction of a run's samples that an independent reader (`studies.reader`: "
                 "5 nearest MNIST digits on blurred pixels, neither the FID network nor the oracles' legibility "
                 f"judge) reads as the run's numeral; the reader's own recall on held-out MNIST is "
                 f"{min(ev.reader_ceiling.values()):.2f}-{max(ev.reader_ceiling.values()):.2f} per numeral. "
                 "Variety: the mean pairwise distance of a run's samples in the FID features over that of the "
                 "without-preference run of the same numeral and seed (1: as varied; 0: one glyph for every z). "
                 "Per run: `rulers.csv`.")
        doc.para("How far each model moved from the without-preference one: the FID between a run's writing and "
                 "the without-preference run's of the same numeral and seed (mean over numerals and seeds); for "
                 f"scale, two seeds of the without-preference model lie {ev.nopref_seed_fid:.0f} apart.")
        doc.table(["user", "readability (mean)", "worst run", "variety vs without preference (mean)", "worst run",
                   "FID to without preference"],
                  [[u, read[u], read_min[u], var[u], var_min[u], ev.to_nopref[u]] for u in names]
                  + [["without preference", read[NOPREF], read_min[NOPREF], 1.0, 1.0, ""]])
    doc.heading("Divergence of styles")
    doc.para("Mean FID between users' writing over numerals (diagonal: between two seeds of the same user): "
             "`divergence_matrix.csv`; per numeral: `divergence_by_numeral.csv`.")
    if len(names) > 1:
        doc.figure("divergence.png", "FID between users' writing, mean over numerals")
    doc.table(["numeral", "inter-user FID", "intra-user FID", "ratio"], ev.per_numeral)
    doc.heading("Win rates (row: the judging oracle's own model against column's model)")
    doc.table(["judge", "vs without preference", *names],
              [[u, win_nopref[u], *ev.win_matrix[i]] for i, u in enumerate(names)])
    if eff:
        doc.heading("Query efficiency")
        doc.para(f"H's accuracy on held-out pairs of the without-preference writing, mean over {eff['cases']}:")
        doc.table(["answers", "random", "active"],
                  [row for k, row in enumerate(zip(eff["answers"], eff["random"], eff["active"])) if k % 5 == 4])
        doc.figure("query_efficiency.png", "H's held-out accuracy against answers, random against active pairs")
    doc.heading("Figures")
    doc.figure("samples.png", "Final writing per user (rows: numerals)")
    doc.figure("learning_curves.png", "Discriminator output during training")
    if any(c["h_accuracy"] for c in meta["curves"]):
        doc.figure("preference_curve.png", "Preference network's training accuracy at each round")
    doc.para("Training curves per run (D's, G's and H's losses): `work/group*/curves/training/` "
             f"(TorchRL's {study.logger} logger)." if study.logger != "none" else
             "Training curves per run: not logged (`--logger none`).")
    doc.heading("Users")
    by_name = {getattr(u, "name", None): u for u in (users or [])}
    for u in names:
        doc.heading(u, 3)
        if u in by_name:
            doc.para(f"Taste: {_taste(by_name[u])}.")
        doc.para(f"Survey grade {grades[u]}; own-model win rate against the without-preference model "
                 f"{win_nopref[u]:.2f}; H's held-out agreement with the user's utility {h_acc[u]:.2f} "
                 f"({ev.h_acc_decided.get(u, float('nan')):.2f} on the pairs the user decides, "
                 f"{ev.h_acc_human.get(u, float('nan')):.2f} on human digits); answers "
                 f"{sum(v for r, v in meta['answers'].items() if r.split('/')[0] == u)}.")
        doc.table(["numeral", f"FID against MNIST: {u}", "without preference"],
                  [[d, ev.t3[(u, d)], ev.t3[(NOPREF, d)]] for d in nums])
        doc.figure(f"samples/{u}.png", f"{u}'s final writing (rows: numerals)")
    doc.heading("Without preference network", 3)
    doc.para("The discriminator-only framework (no user): the reference of Table 3 and of the win rates.")
    doc.figure(f"samples/{NOPREF}.png", "the without-preference model's final writing (rows: numerals)")
    return doc


def report_steps(ev: Evaluation, meta: dict) -> int:
    """Steps of :func:`write_report` for its phase's progress: tables, figures, the two pages."""
    return 1 + len(figure_names(ev, meta)) + 2


def write_report(study: StudyConfig, cfg: HitlConfig, ev: Evaluation, images: dict, meta: dict, out: Path,
                 users=None, cost: dict | None = None, phase: Phase | None = None) -> dict:
    """Every file of the report; returns the findings (also in ``findings.json``).  ``cost``
    (CPU, memory; the disk is measured here, after the figures): the run's cost section."""
    from studies.ten_users.cost import disk_summary

    phase = phase or NoPhase()
    phase.stage("tables")
    write_tables(ev, out)
    phase.advance()
    write_figures(ev, images, meta, out, phase)
    findings = findings_of(ev, meta)
    json.dump(findings, open(out / "findings.json", "w"), indent=1, default=float)
    if cost is not None:
        cost = {**cost, "disk": disk_summary(out)}
    doc = report_document(study, cfg, ev, meta, out, users, cost)
    phase.stage("report.md and report.html")
    (out / "report.md").write_text(doc.markdown())
    phase.advance()
    from sim.files import write_atomic

    write_atomic(out / "report.html", doc.html("Ten-user study").encode())
    phase.advance()
    if cost is not None:
        findings["cost"] = {"memory": cost.get("memory", {}), "disk": cost["disk"]}
    return findings

"""The study's report: CSV tables, PNG figures, ``report.md`` and ``findings.json``, all written
from an :class:`~studies.ten_users.evaluate.Evaluation`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hitl.config import HitlConfig
from hitl.runs import NOPREF, run_name
from studies.report import markdown_table, save_curves, save_grid_figure, save_heatmap, write_csv
from studies.ten_users.config import StudyConfig
from studies.ten_users.evaluate import GRADES, D_ONLY, Evaluation


def findings_of(ev: Evaluation, meta: dict) -> dict:
    """The study's findings (``findings.json``)."""
    return {
        "nopref_smallest_fid_numerals": ev.nopref_best, "numerals": len(ev.nums),
        "inter_user_fid": ev.inter_mean, "intra_user_fid": ev.intra_mean, "divergence_ratio": ev.divergence_ratio,
        "permutation": ev.perm, "win_rate_vs_nopref": ev.win_nopref, "win_matrix": ev.win_matrix.tolist(),
        "survey": ev.grades, "h_accuracy": ev.h_acc, "table3": {f"{u}/{d}": v for (u, d), v in ev.t3.items()},
        "query_efficiency": ev.efficiency, "answers": meta["answers"],
    }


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
    eff = ev.efficiency
    if eff:
        write_csv(out / "query_efficiency.csv", ["answers", "random", "active"],
                  list(zip(eff["answers"], eff["random"], eff["active"])))


def write_figures(ev: Evaluation, images: dict, meta: dict, out: Path) -> None:
    names, nums, seed0 = ev.names, ev.nums, ev.seeds[0]
    figs = {}
    for u in names + [D_ONLY]:
        figs[u or NOPREF] = np.stack([images[run_name(u, d, seed0)][:16, 0] for d in nums])
    save_grid_figure(out / "samples.png", figs, "Final writing per user (rows: numerals; 16 samples each, seed "
                     f"{seed0})", ncols=4)
    for u, fig in figs.items():
        save_grid_figure(out / "samples" / f"{u}.png", {u: fig}, f"{u}", ncols=1)
    if len(names) > 1:
        save_heatmap(out / "divergence.png", ev.inter_user, names, "FID between users' writing (diagonal: two seeds "
                     "of one user), mean over numerals")
    curves = meta["curves"]
    it = list(range(len(curves[0]["d_fake"])))
    save_curves(out / "learning_curves.png", {
        "D(real), mean over groups": (it, np.mean([c["d_real"] for c in curves], 0)),
        "D(fake), mean over groups": (it, np.mean([c["d_fake"] for c in curves], 0)),
    }, "Discriminator output during training", "iteration i", "D")
    h_curve = [c["h_accuracy"] for c in curves if c["h_accuracy"]]
    if h_curve:
        xs = [x for x, _ in h_curve[0]]
        ys = np.array([[y for _, y in c] for c in h_curve], np.float64)
        seen = np.isfinite(ys).sum(0)  # a round where no group had a decisive answer stays NaN
        mean_acc = np.where(seen > 0, np.nansum(ys, 0) / np.maximum(seen, 1), np.nan)
        save_curves(out / "preference_curve.png", {"H training accuracy (mean over groups)": (
            xs, mean_acc)}, "Preference network during training",
            "iteration i", "accuracy on the minibatch")
    eff = ev.efficiency
    if eff:
        save_curves(out / "query_efficiency.png", {"random pairs (paper)": (eff["answers"], eff["random"]),
                                                   "active (ensemble disagreement)": (eff["answers"], eff["active"])},
                    "H's held-out accuracy against answers", "answers", "accuracy")


def report_markdown(study: StudyConfig, cfg: HitlConfig, ev: Evaluation, meta: dict) -> str:
    names, nums, seeds, perm, eff = ev.names, ev.nums, ev.seeds, ev.perm, ev.efficiency
    win_nopref, grades, h_acc = ev.win_nopref, ev.grades, ev.h_acc
    lines = ["# Ten-user study (paper 000, section IV)", "",
             f"Users: {', '.join(names)}; numerals {nums}; seeds {seeds}; writer `{study.writer}`; "
             f"T={cfg.T}, H={cfg.H}, S={cfg.S}, K={cfg.K}, N={cfg.N}; {cfg.queries_per_run} answers per user and "
             f"numeral; FID on {ev.n} samples per set against {ev.n} MNIST digits (features of a digit classifier, "
             f"float64). Training: {sum(meta['seconds']):.0f} s of worker time.", "",
             *(["**Upper-bound ablation (`--reward oracle`)**: G was rewarded by each oracle user's true "
                "utility in place of the preference network H; H still learned from the answers.", ""]
               if study.reward == "oracle" else []),
             *(["**Descriptor H (`--h_model descriptors`)**: H was a Bradley-Terry model linear in the style "
                "descriptors and their squares (`oracles.style.descriptors`), fitted to the answers, in place "
                "of the paper's CNN: it reads what the oracles measure, and learns from the answers which way "
                "and how much each user cares.", ""]
               if study.h_model == "descriptors" else []),
             "## Findings", "",
             f"- The without-preference model has the smallest FID in {ev.nopref_best} of {len(nums)} numerals "
             f"(paper: 8 of 10).",
             (f"- Mean inter-user FID {ev.inter_mean:.2f} against intra-user (two seeds) FID {ev.intra_mean:.2f}: ratio "
              f"{ev.divergence_ratio:.2f}" + (f"; permutation test p = {perm['p_value']:.4g} "
                                              f"({perm['permutations']} permutations, null mean ratio "
                                              f"{perm['null_mean']:.2f})." if perm else ".")
              if len(seeds) > 1 else
              f"- Mean inter-user FID {ev.inter_mean:.2f}; the intra-user noise (and so the ratio) needs at least "
              f"two seeds (--seeds 0,1)."),
             f"- Own-model win rate against the without-preference model: min {min(win_nopref.values()):.2f}, "
             f"mean {np.mean(list(win_nopref.values())):.2f} (per user below).", "",
             "## Table 3: FID against MNIST (smallest per row in bold)", "",
             markdown_table(ev.t3_headers, ev.t3_rows, bold_min=True), "",
             "KID beside it: `kid.csv`.", "",
             "## Table 2: satisfaction survey", "",
             markdown_table(["participants", *GRADES], [[len(names), *ev.survey_counts.values()]]), "",
             "Each oracle grades each numeral by the rule of `oracles.survey` and reports the median grade.", "",
             "| user | grade | own win rate vs without preference | H held-out accuracy |", "|---|---|---|---|",
             *[f"| {u} | {grades[u]} | {win_nopref[u]:.2f} | {h_acc[u]:.2f} |" for u in names], "",
             "## Divergence of styles", "",
             "Mean FID between users' writing over numerals (diagonal: between two seeds of the same user): "
             "`divergence_matrix.csv`, `divergence.png`; per numeral: `divergence_by_numeral.csv`.", "",
             markdown_table(["numeral", "inter-user FID", "intra-user FID", "ratio"], ev.per_numeral), "",
             "## Win rates (row: the judging oracle's own model against column's model)", "",
             markdown_table(["judge", "vs without preference", *names],
                            [[u, win_nopref[u], *ev.win_matrix[i]] for i, u in enumerate(names)]), ""]
    if eff:
        lines += ["## Query efficiency", "",
                  f"H's accuracy on held-out pairs of the without-preference writing, mean over {eff['cases']}:", "",
                  markdown_table(["answers", "random", "active"],
                                 [row for k, row in enumerate(zip(eff["answers"], eff["random"], eff["active"]))
                                  if k % 5 == 4]), "",
                  "![query efficiency](query_efficiency.png)", ""]
    lines += ["## Figures", "", "![samples](samples.png)", "", "![learning curves](learning_curves.png)", ""]
    return "\n".join(lines)


def write_report(study: StudyConfig, cfg: HitlConfig, ev: Evaluation, images: dict, meta: dict, out: Path) -> dict:
    """Every file of the report; returns the findings (also in ``findings.json``)."""
    write_tables(ev, out)
    write_figures(ev, images, meta, out)
    findings = findings_of(ev, meta)
    json.dump(findings, open(out / "findings.json", "w"), indent=1, default=float)
    (out / "report.md").write_text(report_markdown(study, cfg, ev, meta))
    return findings

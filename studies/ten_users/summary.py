"""The ten-user study's findings in words and tables: the claims of paper 000 against what a run
measured, H's agreement, the rulers, the cost, per-user and Table 3 tables.  They make the study's
page in ``results/`` and the README's headline (``studies.results``), and print for any run:

    python -m studies.ten_users.summary runs/ten_users            # or .../findings.json
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from sim.errors import Parser, UserError, one_error_path
from sim.files import read_json_object
from studies.ten_users.cost import GROUPS_BESIDES, human_bytes, named_parts, training_cpu_seconds

NOPREF = "nopref"


def divergence_rows(run: Path) -> list[list[str]]:
    """A study folder's per-numeral divergence rows (``[]`` where the CSV is missing)."""
    by_numeral = Path(run) / "divergence_by_numeral.csv"
    if not by_numeral.exists():
        return []
    with open(by_numeral, newline="") as fh:
        return list(csv.reader(fh))[1:]


def load(path: str | Path) -> tuple[dict, list[list[str]]]:
    """A run's findings and its per-numeral divergence rows (``[]`` where the CSV is missing)."""
    p = Path(path)
    p = p / "findings.json" if p.is_dir() else p
    findings = read_json_object(p, "a study's findings (give a study's output folder or its findings.json)")
    for key in ("table3", "win_rate_vs_nopref", "inter_user_fid", "survey"):
        if key not in findings:
            raise UserError(f"{p}: not a ten-user study's findings (no {key!r})")
    return findings, divergence_rows(p.parent)


def _fid(v: float) -> str:
    return f"{v:.0f}"


def claims_table(f: dict, by_numeral: list[list[str]]) -> str:
    t3 = f["table3"]
    nums = sorted({int(k.split("/")[1]) for k in t3})
    users = sorted({k.split("/")[0] for k in t3} - {NOPREF}, key=list(f["win_rate_vs_nopref"]).index)
    misses = []
    for d in nums:
        best = min(users, key=lambda u: t3[f"{u}/{d}"])
        if t3[f"{best}/{d}"] < t3[f"{NOPREF}/{d}"]:
            misses.append(f"{d}: {best}'s {_fid(t3[f'{best}/{d}'])} against {_fid(t3[f'{NOPREF}/{d}'])}")
    n_best, n = f["nopref_smallest_fid_numerals"], f["numerals"]
    rows = ["| claim | measured | holds? |", "|---|---|---|"]
    need = int(np.ceil(0.8 * n))
    rows.append(f"| without-preference model has the smallest FID in at least {need} of {n} numerals | {n_best} of {n}"
                + (f" (not {'; '.join(misses)})" if misses else "") + f" | {'yes' if n_best >= need else 'no'} |")
    ratio = f["divergence_ratio"]
    div = f"{_fid(f['inter_user_fid'])} vs {_fid(f['intra_user_fid'])}, ratio {ratio:.2f}"
    if by_numeral:
        r = {int(row[0]): float(row[3]) for row in by_numeral if row[3] not in ("", "nan")}
        if r:
            lo, hi = min(r, key=r.get), max(r, key=r.get)
            div += (f" (mean of per-numeral ratios {np.mean(list(r.values())):.2f}, from {r[lo]:.2f} for {lo} to "
                    f"{r[hi]:.2f} for {hi})")
    perm = f.get("permutation") or {}
    if perm:
        div += (f"; permutation test p = {perm['p_value']:.2g}, null mean {perm['null_mean']:.2f}, "
                f"null 95% {perm['null_95']:.2f}")
    significant = bool(perm) and perm["p_value"] < 0.05
    holds = "yes" if ratio >= 2 and significant else "significant, but not 2x" if significant else "no"
    rows.append(f"| inter-user FID at least twice the intra-user (two seeds) FID | {div} | {holds} |")
    wins = f["win_rate_vs_nopref"]
    ok = [u for u, w in wins.items() if w >= 0.7]
    low = [f"{u} {w:.2f}" for u, w in wins.items() if w < 0.7]
    rng = [w for u, w in wins.items() if w >= 0.7] or list(wins.values())
    rows.append(f"| every user's oracle prefers its own model to the without-preference model in at least 70% | "
                f"{len(ok)} of {len(wins)} users, {min(rng):.2f} to {max(rng):.2f} (mean "
                f"{np.mean(list(wins.values())):.2f})" + (f"; {', '.join(low)}" if low else "")
                + f" | {'yes' if len(ok) == len(wins) else 'no'} |")
    grades = list(f["survey"].values())
    lows = [f"{u}" for u, g in f["survey"].items() if g != "Good"]
    rows.append(f"| survey (Table 2) | {grades.count('Good')} Good, {grades.count('Fair')} Fair, "
                f"{grades.count('Poor')} Poor" + (f" (not Good: {', '.join(lows)})" if lows else "")
                + " (paper: 5 / 4 / 1) | |")
    eff = f.get("query_efficiency") or {}
    if eff:
        a, r_ = eff["active"][-1], eff["random"][-1]
        rows.append(f"| active against random pair selection | H's held-out accuracy after {eff['answers'][-1]} "
                    f"answers {a:.2f} (active) against {r_:.2f} (random), one draw | undecided: one draw has no "
                    "interval |")
    return "\n".join(rows)


def h_accuracy_line(f: dict) -> str:
    acc = {u: v for u, v in f["h_accuracy"].items() if v == v}
    if not acc:
        return "H's held-out agreement with the true utility: not measured (no oracle users)."
    lo, hi = min(acc, key=acc.get), max(acc, key=acc.get)
    line = (f"H's held-out agreement with the true utility: {acc[lo]:.2f}-{acc[hi]:.2f} ({lo} {acc[lo]:.2f}, "
            f"{hi} {acc[hi]:.2f})")
    dec = {u: v for u, v in f.get("h_accuracy_decided", {}).items() if v == v}
    if dec:
        lo, hi = min(dec, key=dec.get), max(dec, key=dec.get)
        line += (f"; on the pairs the user decides (utility gap above its Both threshold) "
                 f"{dec[lo]:.2f}-{dec[hi]:.2f} ({lo} {dec[lo]:.2f}, {hi} {dec[hi]:.2f})")
    hum = {u: v for u, v in f.get("h_accuracy_human", {}).items() if v == v}
    if hum:
        lo, hi = min(hum, key=hum.get), max(hum, key=hum.get)
        line += (f"; on human digits of the numeral (MNIST, decided pairs; no generator was optimised "
                 f"against H there) {hum[lo]:.2f}-{hum[hi]:.2f} ({lo} {hum[lo]:.2f}, {hi} {hum[hi]:.2f})")
    return line + "."


def rulers_line(f: dict) -> str:
    """The rulers: readability by the independent reader and variety against the D-only run."""
    if "readability" not in f:
        return "Readability and variety: not in these findings (measured since the rulers were added)."
    read = {u: v for u, v in f["readability"].items() if u != NOPREF}
    var = {u: v for u, v in f["variety_vs_nopref"].items() if u != NOPREF}
    lo, hi = min(read, key=read.get), max(read, key=read.get)
    ceil = f["reader_ceiling"].values()
    vlo, vhi = min(var, key=var.get), max(var, key=var.get)
    worst = min((v, u) for u, v in f["variety_vs_nopref_min"].items() if u != NOPREF)
    runs = sum(1 for r in f["answers"] if r.split("/")[0] != NOPREF) or len(read)
    return (f"Readability (the independent kNN reader, recall {min(ceil):.2f}-{max(ceil):.2f} on held-out MNIST): "
            f"users' writing {read[lo]:.2f}-{read[hi]:.2f} ({lo} {read[lo]:.2f}, {hi} {read[hi]:.2f}; worst run "
            f"{min(f['readability_min'][u] for u in read):.2f}), the without-preference model "
            f"{f['readability'][NOPREF]:.2f}.  Variety against the without-preference run: {var[vlo]:.2f}-"
            f"{var[vhi]:.2f} ({vlo} {var[vlo]:.2f}, {vhi} {var[vhi]:.2f}), worst run {worst[0]:.2f} ({worst[1]}); "
            f"{f['runs_below_half_variety']} of {runs} preference runs below 0.5."
            + (f"  FID to the without-preference model (same numeral and seed): {min(f['fid_to_nopref'].values()):.0f}-"
               f"{max(f['fid_to_nopref'].values()):.0f} "
               f"({min(f['fid_to_nopref'], key=f['fid_to_nopref'].get)} nearest); "
               f"its own two seeds lie {f['nopref_seed_fid']:.0f} apart." if f.get("fid_to_nopref") else ""))


def cost_line(f: dict) -> str:
    cpu = f.get("cpu_seconds") or {}
    if not cpu:
        return "Cost: not recorded in these findings."
    parts = cpu.get("training_by_part", {})
    train = training_cpu_seconds(parts)
    besides = cpu.get("groups_besides_training")  # absent from older findings
    total = train + (besides or 0.0) + cpu.get("evaluation", 0.0) + cpu.get("report", 0.0)
    named = ", ".join(f"{k} {v:,.0f}" for k, v in named_parts(parts))
    groups = "" if besides is None else f"; {GROUPS_BESIDES} {besides:,.0f}"
    line = (f"Cost: {total:,.0f} CPU-seconds of user time in all (training {train:,.0f}: {named}{groups}; "
            f"evaluation {cpu.get('evaluation', 0.0):,.0f}; report {cpu.get('report', 0.0):,.0f})")
    mem = (f.get("cost") or {}).get("memory")
    if mem:
        line += (f", peak memory {human_bytes(mem['training_worker_peak_bytes'])} per training worker (at most "
                 f"{human_bytes(mem['training_at_once_bound_bytes'])} for the workers at once)")
    disk = (f.get("cost") or {}).get("disk")
    if disk:
        line += f", {human_bytes(disk['study_folder_bytes'])} on disk ({human_bytes(disk['work_bytes'])} of it `work/`)"
    wall = f.get("wall_seconds") or {}
    if "total" in wall:
        line += (f"; wall time {wall['total'] / 60:.0f} min (training {wall['training'] / 60:.0f} min, evaluation "
                 f"and report {(wall['evaluation'] + wall['report']) / 60:.1f} min)")
    return line + "."


def summary_text(f: dict, by_numeral: list[list[str]]) -> str:
    return "\n\n".join([claims_table(f, by_numeral), h_accuracy_line(f), rulers_line(f), cost_line(f)]) + "\n"


def users_of(f: dict) -> list[str]:
    return list(f["win_rate_vs_nopref"])


def per_user_table(f: dict) -> str:
    """One row per user: own-model win rate, survey grade, H's agreement, readability, variety."""
    def cell(key, u):
        v = (f.get(key) or {}).get(u)
        return "" if v is None or v != v else f"{v:.2f}"

    rows = ["| user | own-model win rate | survey | H agreement | H agreement, decided pairs | H on human digits | "
            "readability (worst run) | variety (worst run) |", "|---|---|---|---|---|---|---|---|"]
    for u in users_of(f):
        rows.append(f"| {u} | {f['win_rate_vs_nopref'][u]:.2f} | {f['survey'].get(u, '')} | {cell('h_accuracy', u)} | "
                    f"{cell('h_accuracy_decided', u)} | {cell('h_accuracy_human', u)} | "
                    f"{cell('readability', u)} ({cell('readability_min', u)}) | "
                    f"{cell('variety_vs_nopref', u)} ({cell('variety_vs_nopref_min', u)}) |")
    if "readability" in f:
        rows.append(f"| without preference | | | | | | {cell('readability', NOPREF)} "
                    f"({cell('readability_min', NOPREF)}) | |")
    return "\n".join(rows)


def table3(f: dict) -> str:
    """Table 3: FID against MNIST per user (rows) and numeral (columns), the smallest in bold."""
    t3 = f["table3"]
    nums = sorted({int(k.split("/")[1]) for k in t3})
    names = [*users_of(f), NOPREF]
    rows = ["| user | " + " | ".join(map(str, nums)) + " |", "|---|" + "---|" * len(nums)]
    best = {d: min(names, key=lambda u: t3[f"{u}/{d}"]) for d in nums}
    for u in names:
        label = "without preference" if u == NOPREF else u
        cells = [f"**{_fid(t3[f'{u}/{d}'])}**" if best[d] == u else _fid(t3[f"{u}/{d}"]) for d in nums]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def results_study():
    """The ten-user study's page and blocks in ``results/`` (:mod:`studies.results`)."""
    from studies.provenance import Study

    def parts(data):
        return data["findings"], data.get("divergence_by_numeral", [])

    def page(data):
        f, by = parts(data)
        return "\n\n".join(["## Paper 000's claims", claims_table(f, by), h_accuracy_line(f), rulers_line(f),
                             "## Per user", per_user_table(f),
                             "## Table 3: FID against MNIST (smallest per numeral in bold)", table3(f),
                             "## Cost", cost_line(f)]) + "\n"

    def blocks(data):
        f, by = parts(data)
        return {"headline": "\n\n".join([claims_table(f, by), h_accuracy_line(f), rulers_line(f)]),
                "cost": cost_line(f)}

    return Study("ten_users", "Ten-user study (paper 000)", page, blocks,
                 extra=lambda run: {"divergence_by_numeral": divergence_rows(run)}, figure="samples.png")


def main(argv=None) -> None:
    ap = Parser(prog="python -m studies.ten_users.summary", description=__doc__.split("\n\n")[0])
    ap.add_argument("findings", nargs="?", default="runs/ten_users",
                    help="a study's output folder or its findings.json (default runs/ten_users)")
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        sys.stdout.write(summary_text(*load(args.findings)))


if __name__ == "__main__":
    main()

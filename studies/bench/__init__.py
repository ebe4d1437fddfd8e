"""``python -m studies.bench [--out runs/bench]``: the speed report (``speed_report.md``, ``.csv``).

Everything is measured in one run, in CPU seconds of this process (``time.process_time``: the
other processes sharing the machine do not count), one torch thread (as the study trains):

* the writers' numerals per CPU second (fast writer; the pybullet arm, ``writer4`` and ``kuka``);
* the stacked critic's formulations compared (``studies.bench.formulations``);
* Algorithm 2 part by part for the study's first training group and for one run alone
  (``studies.bench.timing``): iterations before and after H, preference rounds with H's
  training at the answer counts of the schedule, the final sampling; each part against its
  arithmetic floor, at peak and at the networks' own sizes (``studies.bench.floor``);
* the evaluation and the report of the full study (on writing of the study's size);
* the full study's projected wall time on an idle machine: the groups' schedules added up,
  ``workers`` at a time, then evaluation and report.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

from sim.errors import Parser
from sim.machine import cpu_model
from studies.bench.floor import ZERO, Floor, peak_rate
from studies.bench.timing import (PARTS, fit_seconds, iteration_floors, round_floors, schedule, stack_seconds,
                                  time_evaluation, time_stack)


def counted_step_flops(algo, i: int) -> int:
    """FLOPs that torch's counter sees in ``algo.step(i)`` (matmuls and convolutions).  Only for
    one run: torch 2.13's counter ignores ``groups`` in ``convolution_backward``, so it
    overcounts the stacked (grouped) critics' backward passes by the number of runs per group."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        algo.step(i)
    return int(counter.get_total_flops())


def writer_rate(writer, batch: int, seconds: float = 1.0) -> float:
    """Numerals per CPU second of ``writer.write`` on random valid trajectories of ``batch``."""
    from sim.calibration import random_trajectories

    xi = random_trajectories(batch, seed=0, n_points=writer.n_points)
    writer.write(xi)
    spent, n = 0.0, 0
    while spent < seconds or n < 3:
        t = time.process_time()
        writer.write(xi)
        spent, n = spent + time.process_time() - t, n + 1
    return batch * n / spent


def part_rows(label: str, stack: dict, cfg, peak: float) -> list[dict]:
    """measured / floor rows of one stack: per iteration and part, per round, and the whole schedule."""
    R, P = stack["runs"], stack["preference_runs"]
    rows = []

    def row(part, measured, floor: Floor):
        rows.append({"stack": label, "part": part, "measured_ms": measured * 1e3, "flops_M": floor.flops / 1e6,
                     "peak_floor_ms": floor.peak_s * 1e3, "size_floor_ms": floor.size_s * 1e3,
                     "vs_peak": measured / floor.peak_s if floor.peak_s else float("nan"),
                     "vs_size": measured / floor.size_s if floor.size_s else float("nan")})

    total_floor = ZERO
    n = schedule(cfg)
    for phase, after in (("before_h", False), ("after_h", True)):
        fl = iteration_floors(cfg, R, P, after, peak)
        name = "iteration, i <= H" if not after else "iteration, i > H"
        for part in PARTS:
            if part in stack[phase] and part != "preference":
                row(f"{name}: {part}", stack[phase][part], fl.get(part, ZERO))
        it_floor = sum(fl.values(), ZERO)
        row(f"{name}: all", sum(stack[phase].values()), it_floor)
        total_floor = total_floor + it_floor * n[phase]
    if "round" in stack:
        rp = stack["round_parts"]
        fl_after = sum(iteration_floors(cfg, R, P, True, peak).values(), ZERO)
        fits = {}
        for t in sorted(int(k) for k in stack["fit_at"]):
            fits[t] = round_floors(cfg, P, stack["fit_at"][t]["answers"], peak)["fit"]
            row(f"round {t}: H's training ({stack['fit_at'][t]['answers']} answers per run)",
                stack["fit_at"][t]["fit_s"], fits[t])
        select = round_floors(cfg, P, cfg.K, peak)["select"]
        row("round: selection (H's scores)", rp.get("select", 0.0), select)
        row("round: the users' answers and the log", rp.get("gather", 0.0), ZERO)
        ts = sorted(fits)
        for t in range(1, n["rounds"] + 1):  # H's floor between the timed rounds: linear, as its time
            lo = max([u for u in ts if u <= t] or [ts[0]])
            hi = min([u for u in ts if u >= t] or [ts[-1]])
            w = 0.0 if hi == lo else (t - lo) / (hi - lo)
            total_floor = total_floor + fl_after + select + fits[lo] * (1 - w) + fits[hi] * w
    else:
        total_floor = total_floor + sum(iteration_floors(cfg, R, P, True, peak).values(), ZERO) * n["rounds"]
    secs = stack_seconds(stack, cfg)
    row(f"training: {cfg.T} iterations (without the final sampling)",
        secs["before_h"] + secs["after_h"] + secs["rounds"],
        total_floor)
    return rows


def run_bench(out: Path, stack: int = 0, seconds: float = 1.0, regular: int = 5, rounds: int = 3,
              evaluation: bool = True, arm: bool = True) -> dict:
    import torch

    torch.set_num_threads(1)
    from hitl.config import HitlConfig
    from hitl.runs import RunSpec
    from oracles import load_panel
    from sim.fast_writer import FastWriter
    from studies.bench.formulations import compare
    from studies.ten_users.config import StudyConfig
    from studies.ten_users.plan import plan_runs, split_groups

    t_start, c_start = time.time(), time.process_time()
    study, cfg = StudyConfig(), HitlConfig()
    panel = load_panel()
    sources = {u.name: u for u in panel}
    runs = plan_runs(study, [u.name for u in panel])
    groups = split_groups(runs, study.groups)
    group = groups[0] if stack <= 0 else groups[0][:stack]
    r = {"cpu": cpu_model(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
         "load_start": os.getloadavg(), "hitl": asdict(cfg), "study_runs": len(runs),
         "groups": [len(g) for g in groups], "workers": study.workers}
    r["peak_flops"] = peak_rate()
    fast = FastWriter()
    r["writers"] = {f"fast, batch {b}": writer_rate(fast, b, seconds) for b in (64, 4096)}
    if arm:
        from sim.arm import ArmWriter

        for name in ("writer4", "kuka"):
            w = ArmWriter(arm=name)
            try:
                r["writers"][f"arm {name}"] = writer_rate(w, 64, seconds)
            finally:
                w.close()
    r["formulations"] = compare(len(group), cfg.N, seconds)
    r["stack"] = time_stack(group, sources, cfg, regular, rounds)
    r["one"] = time_stack([RunSpec.of("Ada", 1, 0)], sources, cfg, regular, rounds)
    r["rows"] = (part_rows(f"stack of {len(group)} runs", r["stack"], cfg, r["peak_flops"])
                 + part_rows("one run", r["one"], cfg, r["peak_flops"]))
    # projection: every group as the timed stack (scaled by its size), `workers` at a time
    scale = len(groups[0]) / len(group)
    per_group = {k: v * scale for k, v in stack_seconds(r["stack"], cfg).items()}
    r["group_s"] = per_group
    r["training_projected_s"] = math.ceil(len(groups) / study.workers) * sum(per_group.values())
    if evaluation:
        import numpy as np

        from sim.calibration import random_trajectories

        xi = random_trajectories(study.samples * len(runs), seed=2, n_points=cfg.N_p)
        imgs = fast.write(xi).images.reshape(len(runs), study.samples, 1, 28, 28)
        index = {s.run: k for k, s in enumerate(runs)}
        r["evaluation"] = time_evaluation(study, cfg, panel, runs, lambda run: np.asarray(imgs[index[run]], np.float32))
    ev = r.get("evaluation", {})
    r["projected_s"] = r["training_projected_s"] + ev.get("evaluation_s", 0.0) + ev.get("report_s", 0.0)
    one = r["one"]
    if "round" in one:  # the longest a person waits between two pairs: H's last training, S iterations, selection
        last = schedule(cfg)["rounds"]
        r["terminal_wait_s"] = (fit_seconds(one, last) + (cfg.S - 1) * sum(one["after_h"].values())
                                + sum(v for k, v in one["round"].items() if k != "preference")
                                + one["round_parts"].get("select", 0.0))
    r["bench_wall_s"], r["bench_cpu_s"] = time.time() - t_start, time.process_time() - c_start
    r["load_end"] = os.getloadavg()
    out.mkdir(parents=True, exist_ok=True)
    (out / "speed_report.json").write_text(json.dumps(r, indent=1, default=str))
    with open(out / "speed_report.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(r["rows"][0]))
        w.writeheader()
        w.writerows(r["rows"])
    (out / "speed_report.md").write_text(markdown(r, cfg, scale))
    return r


def _ms(x: float) -> str:
    return f"{x:,.1f}" if x < 100 else f"{x:,.0f}"


def markdown(r: dict, cfg, scale: float) -> str:
    from studies.report import markdown_table

    st = r["stack"]
    lines = [
        "# Speed report", "",
        f"`python -m studies.bench`, one run ({r['bench_cpu_s']:.0f} CPU s, {r['bench_wall_s']:.0f} s wall) on "
        f"{r['cpu']}, {r['cores']} cores, one torch thread. Every time is CPU seconds of the measuring process, so "
        f"the load of others (load average {r['load_start'][0]:.2f} at the start, {r['load_end'][0]:.2f} at the end) "
        "counts only through shared caches and clocks.", "",
        "## Writers", "",
        markdown_table(["writer", "numerals per CPU second"], [[k, f"{v:,.0f}"] for k, v in r["writers"].items()]), "",
        f"## The stacked critic's formulations ({st['runs']} runs x {cfg.N} images, forward + backward)", "",
        markdown_table(["formulation", "CPU ms", "x fastest", "max |output - ConvCritic|", "ConvCritic's"],
                       [[f["formulation"], _ms(f["cpu_s"] * 1e3), f"{f['vs_fastest']:.2f}", f"{f['max_abs_diff']:.1e}",
                         "yes" if f["is_convcritic"] else ""] for f in r["formulations"]]), "",
        "## Algorithm 2 part by part against its arithmetic floor", "",
        f"The floors count the multiply-adds of G, D and H only (`studies.bench.floor`): **peak** at the rate of a "
        f"large matrix product ({r['peak_flops'] / 1e9:.0f} GFLOP per CPU second here), **size** at the rate MKL's "
        "batched product reaches at each layer's own shape. The writer, W(.), pooling, activations, the kNN "
        "entropy, optimiser steps, oracles, the log and the framework are all above them.", "",
        markdown_table(["stack", "part", "CPU ms", "MFLOP", "peak floor ms", "size floor ms", "x peak", "x size"],
                       [[x["stack"], x["part"], _ms(x["measured_ms"]), f"{x['flops_M']:,.0f}",
                         _ms(x["peak_floor_ms"]) if x["peak_floor_ms"] else "",
                         _ms(x["size_floor_ms"]) if x["size_floor_ms"] else "",
                         f"{x['vs_peak']:.1f}" if x["peak_floor_ms"] else "",
                         f"{x['vs_size']:.1f}" if x["size_floor_ms"] else ""]
                        for x in r["rows"]]), "",
        f"Preference rounds: H's training is timed at the answer counts of rounds 1, 3, 10 and 29 ({cfg.K} answers "
        "per round, every pair answered: an upper bound) and interpolated between them. Collection's floor is G's "
        "forward alone: the writer and W(.) are the rest of it (see Writers).", "",
        "## The full study, projected (idle machine)", "",
        f"{r['study_runs']} runs in {len(r['groups'])} groups of {r['groups'][0]} on {r['workers']} worker "
        "processes:", "",
        "- one group: " + ", ".join(f"{k.replace('_', ' ')} {v:.0f} s" for k, v in r["group_s"].items())
        + f" = **{sum(r['group_s'].values()) / 60:.1f} CPU min**"
        + (f" (timed on {st['runs']} runs, scaled by {scale:.2f})" if scale != 1 else ""),
    ]
    if "evaluation" in r:
        ev = r["evaluation"]
        lines.append(f"- evaluation {ev['evaluation_s']:.0f} s and report {ev['report_s']:.0f} s (one process, "
                     "timed on writing of the study's size)")
    lines += [f"- **projected wall time: {r['projected_s'] / 60:.1f} min** (training "
              f"{r['training_projected_s'] / 60:.1f} min, the groups side by side on idle cores)"]
    if "terminal_wait_s" in r:
        lines += ["", f"One run alone (a person at the terminal): the longest wait between two pairs, after the last "
                  f"round's training, is {r['terminal_wait_s']:.2f} CPU s (H's training at "
                  f"{r['one']['fit_at'][max(r['one']['fit_at'])]['answers']} answers, {cfg.S} iterations, selection)."]
    return "\n".join(lines) + "\n"


def results_study():
    """The speed report's page and block in ``results/`` (:mod:`studies.results`)."""
    from hitl.config import HitlConfig
    from studies.report import markdown_table
    from studies.provenance import Study

    def body(data):
        r = data["findings"]
        text = markdown(r, HitlConfig(**r["hitl"]), r["groups"][0] / r["stack"]["runs"])
        return text.split("\n", 2)[2]

    def blocks(data):
        r = data["findings"]
        rows = [[x["stack"], f"{x['measured_ms'] / 1e3:,.0f}", f"{x['vs_peak']:.1f}", f"{x['vs_size']:.1f}"]
                for x in r["rows"] if x["part"].startswith("training")]
        return {"summary": "\n\n".join([
            markdown_table(["writer", "numerals per CPU second"], [[k, f"{v:,.0f}"] for k, v in r["writers"].items()]),
            markdown_table(["training", "CPU s", "x peak floor", "x size floor"], rows),
            f"Projected wall time of the default study on an idle machine: {r['projected_s'] / 60:.1f} min."])}

    return Study("speed", "Speed report", body, blocks, findings_file="speed_report.json")


def main(argv=None):
    from studies.provenance import Stopwatch, command_line, write_stamp

    watch = Stopwatch()
    ap = Parser(prog="python -m studies.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/bench", help="folder of speed_report.md/.csv/.json (default runs/bench)")
    ap.add_argument("--stack", type=int, default=0, help="runs in the timed stack (default 0: the study's first group)")
    ap.add_argument("--seconds", type=float, default=1.0, help="CPU seconds spent on each throughput figure")
    ap.add_argument("--iterations", type=int, default=5, help="iterations timed per phase")
    ap.add_argument("--rounds", type=int, default=3, help="preference rounds timed per stack")
    ap.add_argument("--no-evaluation", action="store_true", help="skip timing the evaluation and report")
    ap.add_argument("--no-arm", action="store_true", help="skip the pybullet arm's writing rate")
    args = ap.parse_args(argv)
    for name, v in (("--stack", args.stack), ("--iterations", args.iterations), ("--rounds", args.rounds)):
        if v < (0 if name == "--stack" else 1):
            ap.error(f"{name} must be {'>= 0' if name == '--stack' else '>= 1'}; got {v}")
    if not args.seconds > 0:
        ap.error(f"--seconds must be positive; got {args.seconds}")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = run_bench(Path(args.out), args.stack, args.seconds, args.iterations, args.rounds,
                  not args.no_evaluation, not args.no_arm)
    write_stamp(Path(args.out), watch, command_line("python -m studies.bench", argv))
    total = [x for x in r["rows"] if x["part"].startswith("training")]
    print(f"report: {Path(args.out) / 'speed_report.md'}")
    for x in total:
        print(f"{x['stack']}: training {x['measured_ms'] / 1e3:.0f} CPU s = {x['vs_peak']:.1f} x peak floor, "
              f"{x['vs_size']:.1f} x size floor")
    print(f"projected study wall time (idle machine): {r['projected_s'] / 60:.1f} min")

"""``python -m studies.bench [--out runs/bench]``: the speed report (``speed_report.md``).

Everything is measured in one run on this machine, one thread per process (as the study trains):

* writers: fast-writer numerals/s at batch 64 and 4096; the pybullet arm's numerals/s on one
  core (``writer4`` and ``kuka``);
* the machine's float32 matrix throughput on one thread (a timed 2048x512 @ 512x512 matmul);
* one Algorithm 2 iteration at the default settings (the paper's T, H, S, K, N) for one run and for a stack of runs (the
  ten-user study's first training group), split into collection (lines 2-3) and learning, and
  a preference-round iteration (line 6-9: the oracles answer, every answer committed to a
  SQLite log, H trained);
* its arithmetic floor: the FLOPs of G, D and H in one iteration (counted layer by layer below,
  and cross-checked by torch's FLOP counter on a real step) over the measured throughput;
* the full study's projected wall time: 2 seeds x (10 users + 1 without preference) x 10
  numerals = 220 runs in ``groups`` stacks of 800 iterations on ``workers`` processes, plus
  the final sampling (FID samples and H's held-out writing).  The evaluation (FID matrices,
  permutation test, query efficiency) is not in the projection.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import tempfile
import time
from dataclasses import asdict
from pathlib import Path


# -- timing -------------------------------------------------------------------------------------
def _times(fn, min_seconds: float = 1.0, min_reps: int = 3, max_reps: int = 1000) -> list[float]:
    """Wall times of repeated calls of ``fn`` (after one warm-up call)."""
    fn()
    out, total = [], 0.0
    while (total < min_seconds or len(out) < min_reps) and len(out) < max_reps:
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
        total += out[-1]
    return out


def matmul_throughput(m: int = 2048, k: int = 512, n: int = 512, seconds: float = 1.0) -> float:
    """float32 FLOP/s of one thread: the best of repeated ``[m, k] @ [k, n]`` products."""
    import torch

    a, b = torch.randn(m, k), torch.randn(k, n)
    return 2 * m * k * n / min(_times(lambda: torch.mm(a, b), seconds, 10))


def writer_rate(writer, batch: int, seconds: float = 1.0) -> float:
    """Numerals per second of ``writer.write`` on random valid trajectories of ``batch``."""
    from sim.calibration import random_trajectories

    xi = random_trajectories(batch, seed=0, n_points=writer.n_points)
    return batch / statistics.median(_times(lambda: writer.write(xi), seconds))


# -- arithmetic floor ----------------------------------------------------------------------------
def critic_layer_flops() -> list[int]:
    """FLOPs (multiply-adds x 2) of each layer of D or H on one image: conv 10@5x5/2 -> 14x14,
    pool -> 7x7, conv 20@3x3 -> 7x7, pool -> 3x3, fc 180 -> 50 -> 1 (``hitl.networks.ConvCritic``)."""
    return [2 * m for m in (14 * 14 * 10 * (1 * 5 * 5), 7 * 7 * 20 * (10 * 3 * 3), 180 * 50, 50 * 1)]


def generator_layer_flops(z_dim: int = 10, n_points: int = 6, hidden=(100, 50)) -> list[int]:
    """FLOPs of each layer of one ``G(z)``: 10 -> 100 -> 50 -> 3 N_p."""
    dims = (z_dim, *hidden, 3 * n_points)
    return [2 * a * b for a, b in zip(dims[:-1], dims[1:])]


def _fwd_bwd(layers: list[int]) -> int:
    """Forward + backward: the weight gradients of every layer and the input gradients of every
    layer but the first (nothing upstream needs them), each as dear as the forward pass."""
    return 3 * sum(layers) - layers[0]


def d_batch(cfg) -> int:
    """Real (and as many written) images per D step."""
    size = getattr(cfg, "d_batch_size", None)  # HitlConfig.d_batch = 0 means N / d_steps
    return int(size if size is not None else getattr(cfg, "d_batch", 0) or cfg.N)


def iteration_flops(cfg, preference: bool = True) -> dict[str, int]:
    """FLOPs of one run's regular iteration (0 < i <= H) of Algorithm 2 by part, and (key
    ``_round``) the extra work of a preference round (H's training steps).  H scores the writing
    only once alpha > 0: from i = 1 under eq. 13, after H under the delayed schedule."""
    c, g = critic_layer_flops(), generator_layer_flops(cfg.z_dim, cfg.N_p)
    N, m = cfg.N, d_batch(cfg)
    E = cfg.ensemble if preference else 0
    return {
        "G forward, the policy in the collector (N)": sum(g) * N,
        f"D: {cfg.d_steps} steps x fwd+bwd on {m} real + {m} written": cfg.d_steps * _fwd_bwd(c) * 2 * m,
        "D forward, the reward (N)": sum(c) * N,
        "H forward, the reward (N)": sum(c) * N * E if cfg.alpha == "paper" else 0,
        "G forward + backward, eq. 11 (N)": _fwd_bwd(g) * N,
        "_round": cfg.h_steps * _fwd_bwd(c) * 2 * cfg.h_batch * E,
    }


def counted_step_flops(algo, i: int) -> int:
    """FLOPs that torch's counter sees in ``algo.step(i)`` (matmuls and convolutions).  (*) Only
    for one run: torch 2.13's counter ignores ``groups`` in ``convolution_backward``, so it
    overcounts the stacked (grouped) critics' backward passes by the number of runs per group."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        algo.step(i)
    return int(counter.get_total_flops())


# -- Algorithm 2 iterations -----------------------------------------------------------------------
def time_iterations(specs, sources, cfg, regular: int = 5, rounds: int = 3, samples=(500, 400)) -> dict:
    """Median seconds of a regular iteration (and its collection part), of a preference-round
    iteration, and of the final sampling, for one stack of runs trained in lockstep."""
    from hitl.log import ComparisonLog
    from hitl.train import Algorithm2

    with tempfile.TemporaryDirectory() as tmp:
        log = ComparisonLog(Path(tmp) / "comparisons.sqlite")  # answers committed as in the study
        algo = Algorithm2(specs, sources, cfg, log=log)
        collect, spent = algo._collect, []

        def timed(i):
            t0 = time.perf_counter()
            out = collect(i)
            spent.append(time.perf_counter() - t0)
            return out

        algo._collect = timed
        algo.step(0)  # warm-up: the collector is built, first calls
        reg, col = [], []
        for i in range(1, 1 + regular):
            t0 = time.perf_counter()
            algo.step(i)
            reg.append(time.perf_counter() - t0)
            col.append(spent[-1])
        first = (cfg.H // cfg.S + 1) * cfg.S  # the first preference round
        rnd = []
        for i in range(first, first + rounds * cfg.S, cfg.S):  # i > H, i mod S == 0
            t0 = time.perf_counter()
            m = algo.step(i)
            rnd.append(time.perf_counter() - t0)
            assert "h_accuracy" in m or algo.pref is None
        t0 = time.perf_counter()
        for n in samples:
            algo.sample(n, seed=1)
        t_sample = time.perf_counter() - t0
        flops = counted_step_flops(algo, 1 + regular) if len(specs) == 1 else None  # (*)
        answers = log.count()
        algo.close()
        log.close()
    return {"runs": len(specs), "preference_runs": sum(s.preference for s in specs),
            "regular_s": statistics.median(reg), "collection_s": statistics.median(col),
            "round_s": statistics.median(rnd), "sample_s": t_sample, "counted_flops": flops,
            "answers_logged": answers}


def rounds_per_run(cfg) -> int:
    return len([i for i in range(cfg.T) if i > cfg.H and i % cfg.S == 0])


def group_seconds(t: dict, cfg) -> float:
    """One stack's projected training time: regular and preference-round iterations, sampling."""
    r = rounds_per_run(cfg)
    return (cfg.T - r) * t["regular_s"] + r * t["round_s"] + t["sample_s"]


# -- the report -----------------------------------------------------------------------------------
def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _fmt(x: float, digits: int = 3) -> str:
    return f"{x:,.{digits}g}" if abs(x) < 1000 else f"{x:,.0f}"


def run_bench(out: Path, stack: int = 0, seconds: float = 1.0, regular: int = 5, rounds: int = 3) -> dict:
    import torch

    torch.set_num_threads(1)
    from hitl.config import HitlConfig
    from hitl.runs import RunSpec
    from oracles import load_panel
    from sim.arm import ArmWriter
    from sim.fast_writer import FastWriter
    from studies.ten_users.config import StudyConfig
    from studies.ten_users.plan import plan_runs, split_groups

    load_start = os.getloadavg()
    t_start = time.time()
    study, cfg = StudyConfig(), HitlConfig()
    panel = load_panel()
    sources = {u.name: u for u in panel}
    runs = plan_runs(study, [u.name for u in panel])
    groups = split_groups(runs, study.groups)
    group = groups[0] if stack <= 0 else groups[0][:stack]

    r = {"cpu": _cpu_name(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
         "load_start": load_start, "hitl": asdict(cfg), "study_runs": len(runs), "groups": [len(g) for g in groups],
         "workers": study.workers}
    fast = FastWriter()
    r["fast"] = {b: writer_rate(fast, b, seconds) for b in (64, 4096)}
    r["arm"] = {}
    for name in ("writer4", "kuka"):
        arm = ArmWriter(arm=name)
        try:
            r["arm"][name] = writer_rate(arm, 64, seconds)
        finally:
            arm.close()
    r["matmul_flops"] = matmul_throughput(seconds=seconds)
    one = [RunSpec.of("Ada", 1, 0)]
    r["one"] = time_iterations(one, sources, cfg, regular, rounds)
    r["stack"] = time_iterations(group, sources, cfg, regular, rounds)
    f_pref = iteration_flops(cfg, preference=True)
    f_nopref = iteration_flops(cfg, preference=False)
    r["flops"] = f_pref

    def floor(res):  # seconds of arithmetic in one regular iteration of a stack
        p = res["preference_runs"]
        per = {k: v for k, v in f_pref.items() if not k.startswith("_")}
        nop = {k: v for k, v in f_nopref.items() if not k.startswith("_")}
        total = p * sum(per.values()) + (res["runs"] - p) * sum(nop.values())
        return total, total / r["matmul_flops"]

    for key in ("one", "stack"):
        res = r[key]
        res["floor_flops"], res["floor_s"] = floor(res)
        res["ratio"] = res["regular_s"] / res["floor_s"]
        res["learning_ratio"] = (res["regular_s"] - res["collection_s"]) / res["floor_s"]
    # projection: the study's groups on `workers` processes (one core each), stacks as measured
    scale = len(groups[0]) / len(group)
    t_group = group_seconds(r["stack"], cfg) * scale
    r["group_s"] = t_group
    r["projected_s"] = math.ceil(len(groups) / study.workers) * t_group
    r["one_run_alone_s"] = group_seconds(r["one"], cfg)
    r["bench_s"] = time.time() - t_start
    r["load_end"] = os.getloadavg()
    out.mkdir(parents=True, exist_ok=True)
    (out / "speed_report.json").write_text(json.dumps(r, indent=1, default=str))
    (out / "speed_report.md").write_text(markdown(r, cfg, scale))
    return r


def markdown(r: dict, cfg, scale: float) -> str:
    one, st = r["one"], r["stack"]
    R = st["runs"]
    per_round = rounds_per_run(cfg)
    flops_rows = [f"| {k} | {v / 1e6:.2f} |" for k, v in r["flops"].items() if not k.startswith("_")]
    total_pref = sum(v for k, v in r["flops"].items() if not k.startswith("_"))
    lines = [
        "# Speed report", "",
        f"Measured by `python -m studies.bench` in one run ({r['bench_s']:.0f} s) on {r['cpu']}, "
        f"{r['cores']} cores, one torch thread per process. Load average at the start "
        f"{r['load_start'][0]:.2f} / {r['load_start'][1]:.2f} / {r['load_start'][2]:.2f} (1 / 5 / 15 min), at the "
        f"end {r['load_end'][0]:.2f}: the machine is shared, so every figure is a lower bound on its speed.", "",
        "## Writers", "",
        "| writer | numerals/s |", "|---|---|",
        f"| fast, batch 64 | {r['fast'][64]:,.0f} |",
        f"| fast, batch 4096 | {r['fast'][4096]:,.0f} |",
        f"| arm `writer4`, one core | {r['arm']['writer4']:,.0f} |",
        f"| arm `kuka`, one core | {r['arm']['kuka']:,.0f} |", "",
        "## One Algorithm 2 iteration against its arithmetic floor", "",
        f"`HitlConfig` defaults (the paper's T={cfg.T}, H={cfg.H}, S={cfg.S}, K={cfg.K}, N={cfg.N}; d_steps={cfg.d_steps}, "
        f"{d_batch(cfg)} real and {d_batch(cfg)} written images per D step, h_steps={cfg.h_steps}, "
        f"h_batch={cfg.h_batch}). FLOPs of one preference run's regular iteration (backward: the weight "
        "gradients of every layer and the input gradients of all but the first, each costing a forward pass):", "",
        "| part | MFLOP |", "|---|---|", *flops_rows, f"| **total** | **{total_pref / 1e6:.2f}** |", "",
        f"A preference round adds {r['flops']['_round'] / 1e6:.1f} MFLOP (H's {cfg.h_steps} steps on "
        f"{cfg.h_batch} pairs) per preference run; a run without preference network has no H forward. "
        f"Cross-check: torch's FLOP counter (`torch.utils.flop_counter`) finds {r['one']['counted_flops'] / 1e6:.2f} "
        f"MFLOP of convolutions and matmuls in one real step of one run, against {one['floor_flops'] / 1e6:.2f} "
        "counted here.",
        f"Matrix throughput of one thread: {r['matmul_flops'] / 1e9:.1f} GFLOP/s (float32, best of timed "
        "2048x512 @ 512x512 products).", "",
        "| | one run | stack: " + f"{R} runs (per run) |", "|---|---|---|",
        f"| regular iteration | {one['regular_s'] * 1e3:.2f} ms | {st['regular_s'] * 1e3:.1f} ms "
        f"({st['regular_s'] / R * 1e3:.2f} ms) |",
        f"| of which collection (writer, policy) | {one['collection_s'] * 1e3:.2f} ms | "
        f"{st['collection_s'] * 1e3:.1f} ms ({st['collection_s'] / R * 1e3:.2f} ms) |",
        f"| preference-round iteration | {one['round_s'] * 1e3:.1f} ms | {st['round_s'] * 1e3:.0f} ms "
        f"({st['round_s'] / R * 1e3:.2f} ms) |",
        f"| arithmetic floor of a regular iteration | {one['floor_s'] * 1e3:.2f} ms | {st['floor_s'] * 1e3:.1f} ms "
        f"({st['floor_s'] / R * 1e3:.2f} ms) |",
        f"| **iteration / floor** | **{one['ratio']:.1f}** | **{st['ratio']:.1f}** |",
        f"| (iteration - collection) / floor | {one['learning_ratio']:.1f} | {st['learning_ratio']:.1f} |",
        "",
        f"The stack is the study's first training group ({R} of {r['study_runs']} runs, "
        f"{st['preference_runs']} with a preference network). The floor counts only the multiply-adds of G, D "
        "and H; the writer (ink, camera, W), pooling, activations, optimiser steps and the framework "
        "are all above it.", "",
        "## The full study, projected", "",
        f"{r['study_runs']} runs (2 seeds x (10 users + 1 without preference) x 10 numerals) in "
        f"{len(r['groups'])} stacks of {r['groups'][0]} runs, T={cfg.T} iterations of which {per_round} are "
        f"preference rounds, then {500} + {400} samples per run, on {r['workers']} worker processes "
        "(one core each):", "",
        f"- one stack: {r['group_s'] / 60:.1f} min ({cfg.T - per_round} x {st['regular_s'] * scale:.3f} s + "
        f"{per_round} x {st['round_s'] * scale:.2f} s + sampling {st['sample_s'] * scale:.1f} s"
        + (f"; measured on {R} runs, scaled by {scale:.2f}" if scale != 1 else "") + ");",
        f"- **projected training wall time: {r['projected_s'] / 60:.1f} min** "
        f"(ceil({len(r['groups'])} stacks / {r['workers']} workers) x one stack), evaluation not included;",
        f"- for comparison, one run trained alone: {r['one_run_alone_s']:.0f} s, so 220 runs one after "
        f"another on one core would take {220 * r['one_run_alone_s'] / 60:.0f} min.", "",
    ]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m studies.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/bench", help="folder of speed_report.md (default runs/bench)")
    ap.add_argument("--stack", type=int, default=0,
                    help="runs in the timed stack (default 0: the study's whole first group)")
    ap.add_argument("--seconds", type=float, default=1.0, help="time spent on each throughput figure")
    ap.add_argument("--iterations", type=int, default=5, help="regular iterations timed per stack")
    ap.add_argument("--rounds", type=int, default=3, help="preference-round iterations timed per stack")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = run_bench(Path(args.out), args.stack, args.seconds, args.iterations, args.rounds)
    st = r["stack"]
    print(f"report: {Path(args.out) / 'speed_report.md'}")
    print(f"fast writer {r['fast'][64]:,.0f} / {r['fast'][4096]:,.0f} numerals/s (batch 64 / 4096); arm "
          f"{r['arm']['writer4']:,.0f} (writer4), {r['arm']['kuka']:,.0f} (kuka) numerals/s per core")
    print(f"iteration: one run {r['one']['regular_s'] * 1e3:.2f} ms = {r['one']['ratio']:.1f} x floor; stack of "
          f"{st['runs']}: {st['regular_s'] / st['runs'] * 1e3:.2f} ms per run = {st['ratio']:.1f} x floor; "
          f"projected study training {r['projected_s'] / 60:.1f} min")


if __name__ == "__main__":
    main()

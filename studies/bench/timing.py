"""Algorithm 2 timed part by part, in CPU seconds of this process (``Algorithm2.clock``).

For one stack of runs trained in lockstep (the study's first training group, or one run as a
person at the terminal trains), every phase of the schedule: regular iterations before and after
H (after H, H scores the writing), preference rounds (selection, the users' answers committed
to the log, H's training) with H's training timed at the answer counts of the schedule (it
grows with the answers until a minibatch's pairs are all distinct), and the final sampling.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from studies.bench.floor import CRITIC, ZERO, Floor, floor_of, generator_layers

PARTS = ("collect", "discriminator", "preference", "reward", "generator")


def _distinct(n: int, draws: int) -> float:
    """Expected distinct pairs among ``draws`` drawn with replacement from ``n``."""
    return n * (1 - (1 - 1 / n) ** draws) if n else 0.0


def iteration_floors(cfg, runs: int, pref_runs: int, after_h: bool, peak: float) -> dict[str, Floor]:
    """The floor of each part of one iteration (no preference round) of a stack: ``runs``
    runs of which ``pref_runs`` have an H of ``cfg.ensemble`` members."""
    g, E = generator_layers(cfg.z_dim, cfg.N_p), cfg.ensemble
    m, N = cfg.d_batch_size, cfg.N
    h_scores = cfg.alpha == "paper" or after_h  # alpha > 0: H scores the writing (eq. 12)
    return {
        "collect": floor_of(g, runs, N, False, peak),  # the policy's G(z) (lines 2-3)
        "discriminator": floor_of(CRITIC, runs, 2 * m, True, peak) * cfg.d_steps,  # lines 4-5
        "reward": floor_of(CRITIC, runs, N, False, peak) + (  # lines 10-11
            floor_of(CRITIC, pref_runs * E, N, False, peak) if h_scores and pref_runs else ZERO),
        "generator": floor_of(g, runs, N, True, peak),  # line 12
    }


def round_floors(cfg, pref_runs: int, answers: float, peak: float) -> dict[str, Floor]:
    """The floor of a preference round's arithmetic with ``answers`` answered pairs per run:
    H's scores for active selection and ``h_steps`` steps on the minibatch's distinct pairs."""
    E = cfg.ensemble
    pairs = _distinct(max(int(round(answers)), 1), cfg.h_batch)
    fit = floor_of(CRITIC, pref_runs * E, max(int(round(2 * pairs)), 1), True, peak) * cfg.h_steps
    select = floor_of(CRITIC, pref_runs * E, cfg.N, False, peak) if cfg.selection == "active" else ZERO
    return {"select": select, "fit": fit}


def _delta(before: dict, after: dict, n: int) -> dict[str, float]:
    return {k: (after.get(k, 0.0) - before.get(k, 0.0)) / n for k in set(after) | set(before)}


def time_stack(specs, sources, cfg, regular: int = 5, rounds: int = 3, fit_rounds=(1, 3, 10, 29),
               samples=(500, 400)) -> dict:
    """CPU seconds of every phase for one stack (see the module docstring).  ``fit_rounds``:
    the round numbers (1 = the first) at whose answer counts H's training is timed."""
    import torch

    from hitl.log import ComparisonLog
    from hitl.preference import PreferenceLearner
    from hitl.train import Algorithm2

    out = {"runs": len(specs), "preference_runs": sum(s.preference for s in specs)}
    with tempfile.TemporaryDirectory() as tmp:
        log = ComparisonLog(Path(tmp) / "comparisons.sqlite")  # answers committed as in the study
        algo = Algorithm2(specs, sources, cfg, log=log)
        try:
            algo.step(0)  # warm-up: the collector is built, first calls
            snap = algo.clock.snapshot()
            for i in range(1, 1 + regular):
                algo.step(i)
            out["before_h"] = _delta(snap, algo.clock.snapshot(), regular)
            later = [i for i in range(cfg.H + 1, cfg.T) if i % cfg.S][:regular]
            if algo.pref is not None:
                algo.step(later[0])  # warm-up of H's scoring
            snap = algo.clock.snapshot()
            for i in later:
                algo.step(i)
            out["after_h"] = _delta(snap, algo.clock.snapshot(), len(later))
            if algo.pref is not None:
                pr = algo.preference_round
                snap, psnap = algo.clock.snapshot(), pr.clock.snapshot()
                answered = []
                for i in cfg.rounds[:rounds]:
                    before = sum(algo.pref.count(p) for p in range(algo.pref.P))
                    algo.step(i)
                    answered.append((sum(algo.pref.count(p) for p in range(algo.pref.P)) - before) / algo.pref.P)
                out["round"] = _delta(snap, algo.clock.snapshot(), rounds)
                out["round_parts"] = _delta(psnap, pr.clock.snapshot(), rounds)
                out["answered_per_round"] = float(np.mean(answered))
                # H's training at the answer counts of later rounds: a fresh H of the same runs
                # given that many of this writing's pairs
                images = algo.sample(cfg.N, seed=1)[0][algo.pref_idx]
                rng = np.random.default_rng(0)
                fits = {}
                for t in fit_rounds:
                    n = t * cfg.K  # the schedule's answers by round t, every pair answered (an upper bound)
                    h = PreferenceLearner.of([int(s) for s in range(len(algo.pref_idx))], cfg)
                    for p in range(h.P):
                        for a, b in rng.integers(0, cfg.N, (n, 2)):
                            h.add(p, images[p, a].numpy(), images[p, b].numpy(), float(rng.choice([0.0, 0.5, 1.0])))
                    h.fit(1, cfg.h_batch, torch.Generator().manual_seed(0))  # warm-up, the store built
                    c = time.process_time()
                    h.fit(cfg.h_steps, cfg.h_batch, torch.Generator().manual_seed(1))
                    fits[t] = {"answers": n, "fit_s": time.process_time() - c}
                out["fit_at"] = fits
            c = time.process_time()
            for n in samples:
                algo.sample(n, seed=1)
            out["sample_s"] = time.process_time() - c
            out["answers_logged"] = log.count()
        finally:
            algo.close()
            log.close()
    return out


def fit_seconds(stack: dict, t: int, key: str = "fit_s") -> float:
    """H's training in round t (1-based), linear between the timed rounds (flat beyond)."""
    pts = sorted((int(k), v[key]) for k, v in stack["fit_at"].items())
    return float(np.interp(t, [p for p, _ in pts], [s for _, s in pts]))


def schedule(cfg) -> dict[str, int]:
    """Iterations of each kind in one run of Algorithm 2."""
    rounds = len(cfg.rounds)
    before = min(cfg.H + 1, cfg.T)  # i = 0 .. H
    return {"before_h": before, "after_h": cfg.T - before - rounds, "rounds": rounds}


def stack_seconds(stack: dict, cfg) -> dict[str, float]:
    """One stack's CPU seconds over the whole schedule, by phase."""
    n = schedule(cfg)
    out = {"before_h": n["before_h"] * sum(stack["before_h"].values()),
           "after_h": n["after_h"] * sum(stack["after_h"].values())}
    if "round" in stack:
        rp = stack["round_parts"]
        # a round iteration: its regular parts as measured, plus selection, answers and fit
        base = sum(v for k, v in stack["round"].items() if k != "preference")
        out["rounds"] = sum(base + rp.get("select", 0.0) + rp.get("gather", 0.0) + fit_seconds(stack, t)
                            for t in range(1, n["rounds"] + 1))
    else:
        out["rounds"] = n["rounds"] * sum(stack["after_h"].values())
    out["sampling"] = stack["sample_s"]
    return out


def time_evaluation(study, cfg, users, specs_all, images_of) -> dict:
    """CPU seconds of the study's evaluation and report on writing ``images_of(run)``."""
    from studies.ten_users.evaluate import empty_meta, evaluate
    from studies.ten_users.report import write_report

    images = {s.run: images_of(s.run) for s in specs_all}
    flat = {"d_real": [0.5] * cfg.T, "d_fake": [0.5] * cfg.T, "h_accuracy": [(i, 0.5) for i in cfg.rounds]}
    meta = empty_meta()  # what load_results gives, one group's worth of placeholders
    pref = [s.run for s in specs_all if s.preference]
    for key in ("h_accuracy", "h_accuracy_decided", "h_accuracy_human"):
        meta[key] = {r: 0.5 for r in pref}
    meta.update(curves=[flat], answers={r: 0 for r in pref}, seconds=[0.0], cpu_seconds=[{}], group_cpu_seconds=[0.0],
                peak_rss_bytes=[0])
    c = time.process_time()
    ev = evaluate(study, cfg, users, images, meta)
    t_eval = time.process_time() - c
    with tempfile.TemporaryDirectory() as tmp:
        c = time.process_time()
        write_report(study, cfg, ev, images, meta, Path(tmp))
        t_report = time.process_time() - c
    return {"evaluation_s": t_eval, "report_s": t_report}

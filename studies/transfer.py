"""The transfer gap: a finished ten-user study's final generators re-written by the pybullet arm.

``python -m studies.transfer --run runs/ten_users [--arm writer4] [--mode dynamic] [--speed 100]
[--workers 2] [--out DIR]``

Each training group's final generator (its ``checkpoint.pt``, iteration ``T``) draws the same
final samples the study evaluated (``Algorithm2.sample``, the study's seed); the fast writer's
images are checked equal to the study's stored ones, then the arm (``sim.arm``, dynamic by
default: servos, writing speed, the compliant brush) writes the same trajectories.  On the
arm's writing the study's numbers are recomputed with the study's own ``evaluate`` (Table 3's
FID against MNIST, the inter / intra-user divergence ratio and its permutation test, the
own-model win rates against the discriminator-only model), plus readability (the share of
samples the oracles' legibility classifier reads as their numeral), and set beside the fast
writer's.  The goal the issue set: win rates within 0.05 and the divergence ratio within 10%.
Writes ``transfer.md`` and ``transfer.json`` into ``--out`` (default ``RUN/transfer``).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from sim.config import ConfigError, add_dataclass_args, resolve
from sim.errors import Parser, one_error_path
from sim.files import write_atomic

WIN_GOAL = 0.05  # own-model win rates within this of the fast writer's
RATIO_GOAL = 0.10  # the divergence ratio within this fraction of the fast writer's


@dataclass(frozen=True)
class TransferConfig:
    run: str = "runs/ten_users"  # a finished study's folder (study.json, work/group*/checkpoint.pt)
    arm: str = "writer4"  # the arm that re-writes (sim.robots.ARMS)
    mode: str = "dynamic"  # the arm's mode: dynamic (servos and brush) or kinematic
    speed: float = 100.0  # the dynamic arm's writing speed (mm/s)
    workers: int = 2  # processes writing with an arm each
    out: str = ""  # where the report goes ("" = RUN/transfer)

    def __post_init__(self):
        from sim.arm import MODES
        from sim.robots import ARMS

        if self.arm not in ARMS:
            raise ConfigError(f"arm must be one of {', '.join(ARMS)}; got {self.arm!r}")
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}; got {self.mode!r}")
        if not 1.0 <= self.speed <= 1000.0:
            raise ConfigError(f"speed must lie in [1, 1000] mm/s; got {self.speed}")
        if self.workers < 1:
            raise ConfigError(f"workers must be >= 1; got {self.workers}")


def load_study(run: Path):
    """A finished study's settings, users and group jobs (checked before any work)."""
    from hitl.config import HitlConfig
    from studies.ten_users.cli import select_users
    from studies.ten_users.config import StudyConfig
    from studies.ten_users.plan import RESULT, plan_jobs, plan_runs

    ident = run / "study.json"
    if not ident.is_file():
        raise ConfigError(f"{run} holds no study (no study.json); give --run a ten-user study's folder")
    try:
        held = json.loads(ident.read_text())
        study = StudyConfig(**held["study"], out=str(run))
        cfg = HitlConfig(**held["hitl"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{ident} is not a ten-user study's settings ({exc})") from None
    users = select_users(study)
    jobs = plan_jobs(study, cfg, plan_runs(study, [u.name for u in users]), run)
    unfinished = [j.dir for j in jobs
                  if not (Path(j.dir) / RESULT).is_file() or not (Path(j.dir) / "checkpoint.pt").is_file()]
    if unfinished:
        raise ConfigError(f"{run}: the study is not finished (no result or checkpoint in {', '.join(unfinished)})")
    return study, cfg, users, jobs


def final_trajectories(job) -> tuple[dict, dict]:
    """One group's final samples ``{run: [n, N_p, 3]}`` and the fast writer's images of them,
    from its checkpoint (as ``studies.ten_users.train.train_group`` drew them)."""
    import torch

    from hitl.train import Algorithm2
    from oracles import load_panel
    from studies.ten_users.train import preference_model

    torch.set_num_threads(1)
    panel = {u.name: u for u in load_panel(job.panel or None)}
    users = {s.user: panel[s.user] for s in job.specs if s.preference}
    algo = Algorithm2(list(job.specs), users, job.hitl,
                      preference_model=preference_model(job.h_model, job.hitl.ensemble))
    try:
        algo.load_checkpoint(Path(job.dir) / "checkpoint.pt")
        if algo.iteration != job.hitl.T:
            raise ConfigError(f"{job.dir}/checkpoint.pt is at iteration {algo.iteration}, not the final {job.hitl.T}")
        images, xi = algo.sample(job.samples, seed=job.seed)
    finally:
        algo.close()
    xi, images = xi.numpy(), images.numpy()
    return {r: xi[k] for k, r in enumerate(job.runs)}, {r: images[k] for k, r in enumerate(job.runs)}


def _write_with_arm(args):
    """Worker: write trajectory sets with an arm of its own; ``{run: images [n, 1, 28, 28]}``."""
    from sim.arm import ArmWriter
    from sim.dynamics import ArmDynamics

    arm, mode, speed, sets = args
    kwargs = dict(arm=arm, mode=mode)
    if mode == "dynamic":
        probe = ArmWriter(arm=arm)  # the arm's own servo bandwidth
        kwargs["dynamics"] = ArmDynamics(speed=speed, bandwidth=probe.dynamics.bandwidth)
        probe.close()
    w = ArmWriter(**kwargs)
    try:
        return {r: w.write(xi).images for r, xi in sets.items()}
    finally:
        w.close()


def write_with_arm(cfg: TransferConfig, trajectories: dict) -> dict:
    """Every run's trajectories written by the arm, ``cfg.workers`` processes (one arm each)."""
    runs = list(trajectories)
    chunks = [runs[i::cfg.workers] for i in range(cfg.workers)]
    tasks = [(cfg.arm, cfg.mode, cfg.speed, {r: trajectories[r] for r in c}) for c in chunks if c]
    if len(tasks) == 1:
        return _write_with_arm(tasks[0])
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(len(tasks)) as pool:
        out = {}
        for part in pool.map(_write_with_arm, tasks):
            out.update(part)
    return out


def readability(images: dict, nums_of: dict) -> dict:
    """Per run: the share of its samples the oracles' legibility classifier reads as its numeral."""
    from oracles.legibility import class_probabilities

    return {r: float((class_probabilities(v).argmax(1) == nums_of[r]).mean()) for r, v in images.items()}


def summary(ev, read: dict, runs_of_user: dict) -> dict:
    return {
        "table3": {f"{u}/{d}": v for (u, d), v in ev.t3.items()},
        "fid_mean": float(np.mean(list(ev.t3.values()))),
        "inter_user_fid": ev.inter_mean, "intra_user_fid": ev.intra_mean, "divergence_ratio": ev.divergence_ratio,
        "permutation": ev.perm, "win_rate_vs_nopref": ev.win_nopref,
        "readability": {u: float(np.mean([read[r] for r in rs])) for u, rs in runs_of_user.items()},
        "readability_mean": float(np.mean(list(read.values()))),
        "nopref_smallest_fid_numerals": ev.nopref_best,
    }


def gap(fast: dict, arm: dict) -> dict:
    wins = {u: arm["win_rate_vs_nopref"][u] - fast["win_rate_vs_nopref"][u] for u in fast["win_rate_vs_nopref"]}
    ratio_rel = arm["divergence_ratio"] / fast["divergence_ratio"] - 1.0
    return {"win_rate": wins, "win_rate_max_abs": float(max(abs(v) for v in wins.values())),
            "divergence_ratio_rel": float(ratio_rel), "fid_mean_rel": arm["fid_mean"] / fast["fid_mean"] - 1.0,
            "readability_mean": arm["readability_mean"] - fast["readability_mean"],
            "win_goal_met": bool(max(abs(v) for v in wins.values()) <= WIN_GOAL),
            "ratio_goal_met": bool(abs(ratio_rel) <= RATIO_GOAL)}


def report(cfg: TransferConfig, fast: dict, arm: dict, g: dict, seconds: dict) -> str:
    def f2(x):
        return f"{x:.2f}" if x == x else "n/a"

    lines = [f"# Transfer: the study's final generators written by the arm ({cfg.arm}, {cfg.mode}"
             + (f", {cfg.speed:g} mm/s" if cfg.mode == "dynamic" else "") + ")", "",
             f"Study: `{cfg.run}`.  Goal: own-model win rates within {WIN_GOAL}, divergence ratio within "
             f"{RATIO_GOAL:.0%} of the fast writer's.", "",
             "| measure | fast writer | arm | gap |", "|---|---|---|---|",
             f"| mean FID against MNIST (Table 3) | {fast['fid_mean']:.1f} | {arm['fid_mean']:.1f} | "
             f"{g['fid_mean_rel']:+.1%} |",
             f"| inter-user FID | {fast['inter_user_fid']:.1f} | {arm['inter_user_fid']:.1f} | |",
             f"| intra-user FID | {fast['intra_user_fid']:.1f} | {arm['intra_user_fid']:.1f} | |",
             f"| divergence ratio | {f2(fast['divergence_ratio'])} | {f2(arm['divergence_ratio'])} | "
             f"{g['divergence_ratio_rel']:+.1%} ({'within' if g['ratio_goal_met'] else 'outside'} 10%) |",
             f"| permutation test p | {fast['permutation'].get('p_value', float('nan')):.4f} | "
             f"{arm['permutation'].get('p_value', float('nan')):.4f} | |",
             f"| numerals where the model without preference has the smallest FID | "
             f"{fast['nopref_smallest_fid_numerals']} | {arm['nopref_smallest_fid_numerals']} | |",
             f"| readability (legibility classifier) | {fast['readability_mean']:.3f} | "
             f"{arm['readability_mean']:.3f} | {g['readability_mean']:+.3f} |"]
    for u in fast["win_rate_vs_nopref"]:
        lines.append(f"| {u}: own-model win rate | {fast['win_rate_vs_nopref'][u]:.3f} | "
                     f"{arm['win_rate_vs_nopref'][u]:.3f} | {g['win_rate'][u]:+.3f} |")
    lines += ["", f"Largest win-rate gap {g['win_rate_max_abs']:.3f} "
              f"({'within' if g['win_goal_met'] else 'outside'} {WIN_GOAL}).",
              f"Time: sampling {seconds['sampling']:.0f} s, arm writing {seconds['arm']:.0f} s "
              f"({seconds['numerals']} numerals, {cfg.workers} workers), "
              f"evaluation {seconds['evaluation']:.0f} s.", ""]
    return "\n".join(lines)


def results_study():
    """The transfer study's page and block in ``results/`` (:mod:`studies.results`)."""
    from studies.provenance import Study

    def body(data):
        r = data["findings"]
        text = report(TransferConfig(**r["config"]), r["fast"], r["arm"], r["gap"], r["seconds"])
        return text.split("\n", 2)[2]  # without its title: the page has its own

    def blocks(data):
        table = [ln for ln in body(data).splitlines() if ln.startswith("|")]
        return {"summary": "\n".join(table)}

    return Study("transfer", "Transfer: the study's final generators written by the dynamic arm", body, blocks,
                 findings_file="transfer.json")


def run_transfer(cfg: TransferConfig) -> dict:
    from studies.ten_users.evaluate import evaluate, load_results

    run = Path(cfg.run)
    study, hitl, users, jobs = load_study(run)
    out = Path(cfg.out) if cfg.out else run / "transfer"
    t0 = time.time()
    stored, meta = load_results([Path(j.dir) for j in jobs])
    trajectories, nums_of = {}, {}
    for job in jobs:
        xi, fast_images = final_trajectories(job)
        for r in job.runs:  # the checkpoint draws exactly the study's final writing
            if not np.array_equal(np.round(fast_images[r] * 255) / 255, np.round(stored[r] * 255) / 255):
                raise ConfigError(f"{job.dir}: the checkpoint does not redraw the study's final samples of {r}")
        trajectories.update(xi)
        nums_of.update({s.run: s.numeral for s in job.specs})
    t1 = time.time()
    arm_images = write_with_arm(cfg, trajectories)
    t2 = time.time()
    quick = replace(study, efficiency_users=0)  # the query-efficiency experiment does not use the writer
    ev_fast = evaluate(quick, hitl, users, stored, meta)
    ev_arm = evaluate(quick, hitl, users, arm_images, meta)
    runs_of_user = {u.name: [r for r in stored if r.split("/")[0] == u.name] for u in users}
    fast = summary(ev_fast, readability(stored, nums_of), runs_of_user)
    arm = summary(ev_arm, readability(arm_images, nums_of), runs_of_user)
    g = gap(fast, arm)
    seconds = {"sampling": t1 - t0, "arm": t2 - t1, "evaluation": time.time() - t2,
               "numerals": int(sum(len(v) for v in trajectories.values()))}
    result = {"config": asdict(cfg), "fast": fast, "arm": arm, "gap": g, "seconds": seconds}
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "transfer.json", json.dumps(result, indent=1, default=float).encode())
    write_atomic(out / "transfer.md", report(cfg, fast, arm, g, seconds).encode())
    return result


def main(argv=None):
    from studies.provenance import Stopwatch, command_line, write_stamp

    watch = Stopwatch()
    ap = Parser(prog="python -m studies.transfer", description=__doc__.split("\n\n")[0])
    add_dataclass_args(ap, TransferConfig)
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        cfg = resolve(TransferConfig, args)
        r = run_transfer(cfg)
        write_stamp(Path(cfg.out) if cfg.out else Path(cfg.run) / "transfer", watch,
                    command_line("python -m studies.transfer", argv))
    g = r["gap"]
    print(f"report: {Path(cfg.out) if cfg.out else Path(cfg.run) / 'transfer'}/transfer.md")
    print(f"divergence ratio fast {r['fast']['divergence_ratio']:.3f}, arm {r['arm']['divergence_ratio']:.3f} "
          f"({g['divergence_ratio_rel']:+.1%}); largest own-model win-rate gap {g['win_rate_max_abs']:.3f}")


if __name__ == "__main__":
    main()

"""``run_study`` (plan, train, evaluate, report) and the command line of the ten-user study."""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from hitl.config import HitlConfig
from sim.config import ConfigError, add_dataclass_args, load_file, resolve
from studies.ten_users.config import StudyConfig, hitl_config
from studies.ten_users.evaluate import evaluate, load_results
from studies.ten_users.plan import plan_jobs, plan_runs
from studies.ten_users.report import write_report
from studies.ten_users.train import run_training

# options of the study that do not change its numbers (left out of its identity)
_NOT_IDENTITY = ("workers", "progress", "ray", "out")


def select_users(study: StudyConfig):
    """The panel's users the study trains (``--users``, in that order; all by default)."""
    from oracles import load_panel

    users = load_panel(study.panel or None)
    if not study.users:
        return users
    wanted = [u.strip() for u in study.users.split(",") if u.strip()]
    known = {u.name: u for u in users}
    bad = [w for w in wanted if w not in known]
    if bad:
        raise ConfigError(f"unknown user(s) {', '.join(bad)}; the panel has: {', '.join(known)}")
    return [known[w] for w in wanted]


def run_study(study: StudyConfig, base: HitlConfig | None = None) -> dict:
    import torch

    torch.set_num_threads(1)  # small tensors: one thread per process is fastest on few cores
    out = Path(study.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = hitl_config(study, base or HitlConfig())
    users = select_users(study)
    identity = {"study": {k: v for k, v in asdict(study).items() if k not in _NOT_IDENTITY}, "hitl": asdict(cfg)}
    ident_path = out / "study.json"
    if ident_path.exists() and json.load(open(ident_path)) != identity:
        raise ConfigError(f"{out} holds a study with other settings; choose another --out or the same settings")
    json.dump(identity, open(ident_path, "w"), indent=1)
    runs = plan_runs(study, [u.name for u in users])
    t0 = time.time()
    dirs = run_training(study, plan_jobs(study, cfg, runs, out))
    t_train = time.time() - t0
    images, meta = load_results(dirs)
    t1, c1 = time.time(), time.process_time()
    ev = evaluate(study, cfg, users, images, meta)
    t2, c2 = time.time(), time.process_time()
    findings = write_report(study, cfg, ev, images, meta, out)
    findings["wall_seconds"] = {"training": t_train, "evaluation": t2 - t1, "report": time.time() - t2,
                                "total": time.time() - t0}
    # CPU seconds: each group's parts of Algorithm 2 (summed over groups), then this process's
    # evaluation and report
    parts = {}
    for g in meta["cpu_seconds"]:
        for k, v in g.items():
            parts[k] = parts.get(k, 0.0) + v
    findings["cpu_seconds"] = {"training_by_part": parts, "evaluation": c2 - c1, "report": time.process_time() - c2}
    json.dump(findings, open(out / "findings.json", "w"), indent=1, default=float)
    return findings


def parse_configs(args: argparse.Namespace) -> tuple[StudyConfig, HitlConfig]:
    """The study's and the learner's settings: defaults < ``--config`` file < options.  The
    writer has one owner, ``--writer`` (``[study] writer``): a ``--hitl-writer`` (``[hitl]
    writer``) that says otherwise is an error, not silently overwritten."""
    study = resolve(StudyConfig, args, section="study")
    base = resolve(HitlConfig, args, section="hitl", prefix="hitl-")
    file_hitl = load_file(args.config).get("hitl", {}) if args.config else {}
    given = getattr(args, "hitl-writer", None) is not None or (isinstance(file_hitl, dict) and "writer" in file_hitl)
    if given and base.writer != study.writer:
        raise ConfigError(f"the study's writer is set by --writer (or [study] writer) alone: --hitl-writer "
                          f"{base.writer} conflicts with --writer {study.writer}; use --writer {base.writer}")
    return study, base


def main(argv=None):
    from studies import ten_users

    ap = argparse.ArgumentParser(prog="python -m studies.ten_users", description=ten_users.__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="TOML/JSON file with [study] and [hitl] tables")
    add_dataclass_args(ap, StudyConfig)
    group = ap.add_argument_group("Algorithm 2 hyperparameters (HitlConfig)")
    add_dataclass_args(group, HitlConfig, prefix="hitl-")
    args = ap.parse_args(argv)
    try:
        study, base = parse_configs(args)
        t0 = time.time()
        f = run_study(study, base)
    except ConfigError as exc:
        ap.error(str(exc))
    print(f"report: {Path(study.out) / 'report.md'}  ({time.time() - t0:.0f} s)")
    print(f"without-preference smallest FID: {f['nopref_smallest_fid_numerals']}/{f['numerals']}; "
          f"inter/intra-user FID {f['inter_user_fid']:.2f}/{f['intra_user_fid']:.2f}; "
          f"own-model win rate vs without preference: min {min(f['win_rate_vs_nopref'].values()):.2f}")

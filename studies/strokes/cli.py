"""How both strokes studies run: the set-up, the run over the stroke types, and the command line."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from sim.config import ConfigError, add_dataclass_args
from studies.strokes.bench import StrokeBench, prepare
from studies.strokes.config import load_config
from studies.strokes.report import dump_json
from studies.strokes.training import train_types


def start_study(cfg) -> StrokeBench:
    """What both studies do first: their thread count, the output folder with ``config.json``,
    and the bench of real strokes and the judge (checked against ``n_eval``)."""
    import torch

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    dump_json(out / "config.json", cfg.settings())
    bench = prepare(cfg.per_type, seed=cfg.data_seed, judge_seed=cfg.judge_seed, progress=cfg.progress)
    bench.check_eval_size(cfg.n_eval)
    return bench


def run_stroke_study(cfg, desc: str, make_robot, train_type, report) -> dict:
    """A whole study: set up (:func:`start_study`), ``make_robot(cfg)``, ``train_type(cfg, bench,
    name, robot, bar)`` for every stroke type (the robot closed at the end, whatever happens),
    then ``report(cfg, bench, results, wall_seconds, cpu_seconds)`` (this process's CPU time, all
    threads), whose findings are returned."""
    t0, c0 = time.time(), time.process_time()
    bench = start_study(cfg)
    robot = make_robot(cfg)
    results = train_types(cfg, lambda name, bar: train_type(cfg, bench, name, robot, bar), desc, robot.close)
    return report(cfg, bench, results, time.time() - t0, time.process_time() - c0)


def type_line(s: dict, middle: str = "", tail: str = "") -> str:
    """One stroke type's line of the command line's summary: FID at the start (untrained, or cloned) -> kept (its epoch,
    generator and sampling temperature), the real-vs-real floor, variety and accuracy (``middle``
    after the type's name, ``tail`` at the end)."""
    return (f"  {s['stroke_type']:26s}{middle} FID {s['fid_start']:7.1f} -> {s['fid']:6.1f} at "
            f"{s['chosen_epoch']:5d} {s['chosen_generator']:3s} t{s['chosen_temperature']:<4g} "
            f"(real {s['fid_real_vs_real']:5.1f}, "
            f"x{s['fid_over_floor']:5.1f})  variety {s['variety']:.2f}  accuracy {s['accuracy']:.2f}{tail}")


def cli(argv, prog: str, doc: str, cls, section: str, run_study, summary_lines) -> dict:
    """The strokes studies' command line: ``--config`` (top-level keys or a ``[section]`` table)
    and every field of ``cls``; bad values end in the parser's error naming them.  Prints where
    the report is and ``summary_lines(findings)``."""
    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    ap.add_argument("--config", help=f"TOML/JSON file (top-level keys or a [{section}] table)")
    add_dataclass_args(ap, cls)
    args = ap.parse_args(argv)
    try:
        cfg = load_config(cls, args, section)
        f = run_study(cfg)
    except ConfigError as exc:
        ap.error(str(exc))
    print(f"report: {Path(cfg.out) / 'report.md'}  ({f['wall_seconds']:.0f} s wall, {f['cpu_seconds']:.0f} s CPU)")
    for line in summary_lines(f):
        print(line)
    return f

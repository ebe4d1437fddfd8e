"""How both strokes studies run: the set-up, the run over the stroke types, and the command line."""
from __future__ import annotations

import resource
import time
from pathlib import Path

from sim.config import ConfigError, add_dataclass_args
from sim.errors import Parser
from studies.strokes.bench import StrokeBench, prepare
from studies.strokes.config import load_config
from studies.strokes.report import dump_json
from studies.strokes.training import progress_bar, train_types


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
    name, robot, bar)`` for every stroke type (the robot closed at the end, whatever happens), in
    this process or, with ``cfg.workers > 1``, in that many spawned processes
    (:func:`train_types_in_workers`: the same numbers), then ``report(cfg, bench, results,
    wall_seconds, cpu_seconds)`` (the CPU time of this process and its workers, all threads),
    whose findings are returned."""
    t0, c0 = time.time(), cpu_seconds()
    bench = start_study(cfg)
    if cfg.workers > 1 and len(cfg.type_list) > 1:
        results = train_types_in_workers(cfg, bench, make_robot, train_type, desc)
    else:
        robot = make_robot(cfg)
        results = train_types(cfg, lambda name, bar: train_type(cfg, bench, name, robot, bar), desc, robot.close)
    return report(cfg, bench, results, time.time() - t0, cpu_seconds() - c0)


def cpu_seconds() -> float:
    """CPU time of this process (all threads) and of its finished child processes."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


# ---------------------------------------------------------------- the types in worker processes
#
# Every random stream of a type is sim.seeding.stream_seed's of (seed, type, role), so a type
# trains to the same numbers in any process, alone or beside the others (tests/test_strokes_gan.py
# compares a study in one process and in two).  Each worker gets the bench once (pickled), builds
# its own robot and sets the study's thread count; the types go out longest first (their epochs),
# and the results come back in the study's order.

_WORKER: dict = {}


def _start_worker(cfg, bench, make_robot, train_type, ticks) -> None:
    import torch

    torch.set_num_threads(cfg.threads)
    _WORKER.update(cfg=cfg, bench=bench, robot=make_robot(cfg), train_type=train_type, ticks=ticks)


class _Ticks:
    """A worker's stand-in for the progress bar: epochs sent to the main process in tens."""

    def __init__(self, queue, every: int = 10):
        self.queue, self.every, self.n = queue, every, 0

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.n >= self.every:
            self.flush()

    def flush(self) -> None:
        if self.n:
            self.queue.put(self.n)
            self.n = 0


def _train_in_worker(name: str) -> dict:
    w = _WORKER
    ticks = _Ticks(w["ticks"]) if w["ticks"] is not None else None
    try:
        return w["train_type"](w["cfg"], w["bench"], name, w["robot"], ticks)
    finally:
        if ticks is not None:
            ticks.flush()


def train_types_in_workers(cfg, bench, make_robot, train_type, desc: str) -> list[dict]:
    """``train_type`` for every stroke type of ``cfg`` in ``cfg.workers`` spawned processes
    (``train_type`` and ``make_robot`` must be module-level functions), under one progress bar
    in this process; the results in ``cfg.type_list``'s order."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from multiprocessing import get_context
    from queue import Empty

    ctx = get_context("spawn")
    names = list(cfg.type_list)
    ticks = ctx.Queue() if cfg.progress else None
    bar = progress_bar(cfg, desc)
    try:
        with ProcessPoolExecutor(min(cfg.workers, len(names)), mp_context=ctx, initializer=_start_worker,
                                 initargs=(cfg, bench, make_robot, train_type, ticks)) as pool:
            longest_first = sorted(names, key=lambda n: -cfg.epochs_for(n))
            futures = {pool.submit(_train_in_worker, n): n for n in longest_first}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in done:
                    if f.exception() is not None:  # a worker's error ends the study: nothing more starts
                        for p in pending:
                            p.cancel()
                        raise f.exception()
                while bar is not None:
                    try:
                        bar.update(ticks.get_nowait())
                    except Empty:
                        break
            by_name = {futures[f]: f.result() for f in futures}
    finally:
        if bar is not None:
            bar.close()
    return [by_name[n] for n in names]


def type_line(s: dict, middle: str = "", tail: str = "") -> str:
    """One stroke type's line of the command line's summary: FID at the start (untrained, or cloned) -> kept (its epoch,
    generator and sampling temperature), the real-vs-real floor, variety and accuracy (``middle``
    after the type's name, ``tail`` at the end)."""
    return (f"  {s['stroke_type']:26s}{middle} FID {s['fid_start']:7.1f} -> {s['fid']:6.1f} at "
            f"{s['chosen_epoch']:5d} {s['chosen_generator']:3s} t{s['chosen_temperature']:<4g} "
            f"(real {s['fid_real_vs_real']:5.1f}, "
            f"x{s['fid_over_floor']:5.1f}{mean_of_draws(s)})  variety {s['variety']:.2f}  "
            f"accuracy {s['accuracy']:.2f}{tail}")


def mean_of_draws(s: dict) -> str:
    """``, mean of sets x  2.9``: the kept generator's FID over the floor, the mean over its sets
    (``kept_draws``), where the summary has it."""
    return f", mean of sets x{s['mean_over_floor']:5.1f}" if "mean_over_floor" in s else ""


def cli(argv, prog: str, doc: str, cls, section: str, run_study, summary_lines) -> dict:
    """The strokes studies' command line: ``--config`` (top-level keys or a ``[section]`` table)
    and every field of ``cls``; bad values end in the parser's error naming them.  Prints where
    the report is and ``summary_lines(findings)``; leaves ``stamp.json`` beside the findings."""
    from studies.provenance import Stopwatch, command_line, write_stamp

    watch = Stopwatch()
    ap = Parser(prog=prog, description=doc.split("\n\n")[0], usage="%(prog)s [options]")
    ap.add_argument("--config", help=f"TOML/JSON file (top-level keys or a [{section}] table)")
    add_dataclass_args(ap, cls, title="the learner and its levers")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(cls, args, section)
        f = run_study(cfg)
    except ConfigError as exc:
        ap.error(str(exc))
    write_stamp(Path(cfg.out), watch, command_line(prog, argv))
    print(f"report: {Path(cfg.out) / 'report.md'}  ({f['wall_seconds']:.0f} s wall, {f['cpu_seconds']:.0f} s CPU)")
    for line in summary_lines(f):
        print(line)
    return f

"""``python -m hitl.ask``: one person teaches one numeral at the terminal (paper 000's protocol).

    python -m hitl.ask --user Ada --numeral 3 --log runs/ada.sqlite            # 290 answers
    python -m hitl.ask --user Ada --numeral 3 --log runs/ada.sqlite --T 60 --H 20 --S 4 --K 5   # short
    python -m hitl.ask --replay --user Ada --numeral 3 --log runs/ada.sqlite   # retrain from the log

Runs Algorithm 2 (paper defaults ``T=800, H=500, S=10, K=10``) for that one user and numeral
with the person (``hitl.terminal.TerminalSource``) as the feedback source, wrapped by the
comparison log (``hitl.log.LoggedSource``): every answer is committed as its key is pressed,
and the same command resumes at the first pair the log does not hold.  ``--replay`` retrains
from the log without asking anyone (``hitl.log.ReplaySource``).
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import cv2
import numpy as np

from hitl.config import HitlConfig
from hitl.log import ComparisonLog, LogError, ReplaySource
from hitl.runs import RunSpec
from hitl.terminal import SessionQuit, TerminalSource
from hitl.terminal_view import upscale
from sim.config import ConfigError, add_dataclass_args, resolve


def _samples_png(algo, path: Path, n: int = 16) -> Path:
    images, _ = algo.sample(n, seed=0)
    tiles = [upscale(x, 4) for x in images[0].numpy()]
    rows = [np.hstack(tiles[i:i + 4]) for i in range(0, n, 4)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hitl.ask",
        description="Answer the pair comparisons of Algorithm 2 for one user and numeral at this terminal "
                    "(or, with --replay, retrain from the answers in the log without asking).")
    ap.add_argument("--user", required=True, help="your name, as stored with every answer")
    ap.add_argument("--numeral", type=int, required=True, help="the numeral 0-9 to teach")
    ap.add_argument("--log", required=True, help="comparison log (SQLite), created if missing")
    ap.add_argument("--out", help="checkpoint folder (default: the log's path without its suffix)")
    ap.add_argument("--run-seed", type=int, default=0, help="the run's seed: initial G, D, H and pairs")
    ap.add_argument("--replay", action="store_true", help="retrain from the log without asking")
    ap.add_argument("--color", default="auto", choices=("auto", "truecolor", "256", "none"))
    ap.add_argument("--scale", default="auto", help="character cells per pixel, or auto")
    ap.add_argument("--png-dir", help="where s saves pairs as PNG (default: OUT/pairs)")
    ap.add_argument("--config", help="TOML/JSON file with a [hitl] table")
    group = ap.add_argument_group("Algorithm 2 hyperparameters (HitlConfig; paper defaults)")
    add_dataclass_args(group, HitlConfig)
    args = ap.parse_args(argv)
    try:
        cfg = resolve(HitlConfig, args, section="hitl")
    except ConfigError as exc:
        ap.error(str(exc))
    if not 0 <= args.numeral <= 9:
        ap.error(f"--numeral must be 0-9; got {args.numeral}")
    if not args.user.strip():
        ap.error("--user must not be empty")
    from hitl.train import Algorithm2  # torch and the learner only once the arguments are good

    log_path = Path(args.log)
    out = Path(args.out) if args.out else log_path.with_suffix("")
    try:
        spec = RunSpec.of(args.user.strip(), args.numeral, args.run_seed)
    except ValueError as exc:
        ap.error(f"--user: {exc}")
    total = cfg.queries_per_run
    import torch

    torch.set_num_threads(1)
    log = None
    try:
        log = ComparisonLog(log_path, create=not args.replay)
        if args.replay:
            n = log.count(spec.run)
            if n == 0:
                old = [r for r in log.runs() if r.startswith(f"{spec.user}/{spec.numeral}/seed")]
                why = ("\n(runs named user/numeral/seed<N> come from an earlier version, whose seeds this one "
                       "does not retrace: such a log can be read, not replayed)" if old else "")
                ap.exit(2, f"{log_path} holds no answers of run {spec.run}; it has: "
                           f"{', '.join(log.runs()) or 'none'}{why}\n")
            replay_out = out.with_name(out.name + "-replay")
            print(f"replaying {n} answers of {spec.run} from {log_path} (nobody is asked) ...", flush=True)
            algo = Algorithm2([spec], {spec.user: ReplaySource(log, name=spec.user)}, cfg, out_dir=replay_out)
            algo.train()
            print(f"retrained from the log: checkpoint {replay_out / 'checkpoint.pt'}, samples "
                  f"{_samples_png(algo, replay_out / 'samples.png')}")
            algo.close()
            return 0
        source = TerminalSource(spec.user, colour=args.color, scale=args.scale, save_dir=args.png_dir or out / "pairs")
        algo = Algorithm2([spec], {spec.user: source}, cfg, log=log, out_dir=out)
        done = log.count(spec.run)
        print(f"{spec.user}, numeral {spec.numeral}: {total} pair comparisons (T={cfg.T}, H={cfg.H}, S={cfg.S}, "
              f"K={cfg.K}); {done} already answered in {log_path}.\nEach answer is saved the moment you press "
              "its key; q quits and the same command resumes. Training to the first pair ...", flush=True)
        try:
            algo.train()
        except KeyboardInterrupt:  # while the learner trains, between pairs
            raise SessionQuit("interrupted", spec.user, log.count(spec.run), total, source.resume_command) from None
        print(f"\ndone: all {log.count(spec.run)} answers of {spec.run} are in {log_path}; checkpoint in {out}.\n"
              f"Writing trained on your answers: {_samples_png(algo, out / 'samples.png')}\n"
              f"Retrain from these answers without asking: python -m hitl.ask --replay --user {shlex.quote(spec.user)} "
              f"--numeral {spec.numeral} --log {shlex.quote(str(log_path))} (same settings)")
        algo.close()
        return 0
    except SessionQuit as quit_:  # the answers are in the log: say where
        raise quit_.kept_in(log_path) from None
    except LogError as exc:
        hint = "\n(--replay needs the finished session: run it without --replay first)" if args.replay and "no answer" in str(exc) else ""
        ap.exit(2, f"{exc}{hint}\n")
    except ValueError as exc:  # e.g. a checkpoint of other settings in --out
        ap.exit(2, f"{exc}\n")
    finally:
        if log is not None:
            log.close()


if __name__ == "__main__":
    sys.exit(main())

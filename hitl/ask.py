"""``python -m hitl.ask``: one person teaches one numeral at the terminal (paper 000's protocol).

    python -m hitl.ask --user Ada --numeral 3 --log runs/ada.sqlite            # 290 answers
    python -m hitl.ask --user Ada --numeral 3 --log runs/ada.sqlite --T 60 --H 20 --S 4 --K 5   # short
    python -m hitl.ask --replay --user Ada --numeral 3 --log runs/ada.sqlite   # retrain from the log

Runs Algorithm 2 (paper defaults ``T=800, H=500, S=10, K=10``) for that one user and numeral
with the person (``hitl.terminal.TerminalSource``) as the feedback source, wrapped by the
comparison log (``hitl.log.LoggedSource``): every answer is committed as its key is pressed,
and the same command resumes at the first pair the log does not hold.  ``--replay`` retrains
from the log without asking anyone (``hitl.log.ReplaySource``): it verifies the log's chain and
retrains every iteration, whatever its folder already holds.

Every answer carries the digest of the session's settings (``session_settings``): a log whose
answers of this run were given under other settings is refused before anything trains.  A
session is held by one process (``session_locks``): a second start of the same person's run,
or in the same folder, says who holds it.  Every option is checked before the learner starts;
a bad one, a refused log or a full disk ends the command with exit status 2 and one line
(``--debug`` shows the traceback).
"""
from __future__ import annotations

import errno
import shlex
import sys
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from hitl.budget import check_budget
from hitl.config import HitlConfig
from hitl.feedback import check_user_name
from hitl.log import ComparisonLog, LogError, ReplaySource
from hitl.runs import NOPREF, RunSpec
from hitl.terminal import SessionQuit, TerminalSource
from hitl.terminal_view import upscale
from sim.config import ConfigError, add_dataclass_args, check_sections, resolve
from sim.errors import Parser, one_error_path
from sim.files import Lock, private_dir, remove_stale_temps


def _samples_png(algo, path: Path, n: int = 16) -> Path:
    images, _ = algo.sample(n, seed=0)
    tiles = [upscale(x, 4) for x in images[0].numpy()]
    rows = [np.hstack(tiles[i:i + 4]) for i in range(0, n, 4)]
    private_dir(path.parent)
    if not cv2.imwrite(str(path), np.vstack(rows)):
        raise OSError(errno.EIO, "could not write the image", str(path))
    return path


def session_settings(cfg: HitlConfig, spec: RunSpec) -> dict:
    """What a session's answers depend on, bound to each of them in the log (``hitl.log``): the
    hyperparameters of Algorithm 2 and the run (user, numeral, seed)."""
    return {"hitl": cfg.identity(), "run": asdict(spec)}


def session_locks(spec: RunSpec, log_path: Path, out: Path, replay: bool) -> list[Lock]:
    """A person's session held by one process: its checkpoint folder, and (answering) its run
    in the log, whatever folder another start names.  Released when the process ends."""
    what = f"{spec.user}'s {'replay' if replay else 'session'} of numeral {spec.numeral}"
    locks = [Lock(out / ".lock", what, subject=f"the session folder {out}")]
    if not replay:
        name = f".{log_path.name}.{spec.user}-{spec.numeral}-s{spec.seed}.lock"
        subject = f"{spec.user}'s numeral {spec.numeral} in {log_path}"
        locks.append(Lock(log_path.with_name(name), what, subject=subject))
    return locks


def check_options(args) -> tuple[HitlConfig, RunSpec]:
    """Every option checked before anything trains or asks."""
    check_sections(args.config, {"hitl"})
    cfg = resolve(HitlConfig, args, section="hitl")
    check_budget(1, cfg, what="the session's training")
    if not 0 <= args.numeral <= 9:
        raise ConfigError(f"--numeral must be 0-9; got {args.numeral}")
    try:
        user = check_user_name(args.user)
    except ValueError as exc:
        raise ConfigError(f"--user: {exc}") from None
    if user == NOPREF:
        raise ConfigError(f"--user: {NOPREF!r} names the runs without a preference network; choose another name")
    try:  # the terminal's own options, before the learner trains to the first pair
        TerminalSource(user, colour=args.color, scale=args.scale, stdin=sys.stdin, stdout=sys.stdout)
    except ValueError as exc:
        raise ConfigError(f"--color/--scale: {exc}") from None
    return cfg, RunSpec.of(user, args.numeral, args.run_seed)


def main(argv=None) -> int:
    ap = Parser(
        prog="python -m hitl.ask",
        description="Answer the pair comparisons of Algorithm 2 for one user and numeral at this terminal "
                    "(or, with --replay, retrain from the answers in the log without asking).")
    ap.add_argument("--user", required=True, help="your name, as stored with every answer")
    ap.add_argument("--numeral", type=int, required=True, help="the numeral 0-9 to teach")
    ap.add_argument("--log", required=True, help="comparison log (SQLite), created if missing")
    ap.add_argument("--out", help="checkpoint folder (default: the log's path without its suffix)")
    ap.add_argument("--run-seed", type=int, default=0, help="the run's seed: initial G, D, H and pairs")
    ap.add_argument("--replay", action="store_true", help="retrain from the log without asking")
    ap.add_argument("--color", default="auto", choices=("auto", "truecolor", "256", "none"),
                    help="how the pair is drawn: auto (from the terminal), truecolor, 256 colours or none")
    ap.add_argument("--scale", default="auto", help="character cells per pixel, or auto")
    ap.add_argument("--png-dir", help="where s saves pairs as PNG (default: OUT/pairs)")
    ap.add_argument("--config", help="TOML/JSON file with a [hitl] table")
    group = ap.add_argument_group("Algorithm 2 hyperparameters (HitlConfig; paper defaults)")
    add_dataclass_args(group, HitlConfig)
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug, resumes=True):
        return _run(args)


def _run(args) -> int:
    cfg, spec = check_options(args)
    from hitl.train import Algorithm2  # torch and the learner only once the arguments are good

    log_path = Path(args.log)
    if args.replay and not log_path.is_file():
        raise LogError(f"no comparison log at {log_path}")
    out = Path(args.out) if args.out else log_path.with_suffix("")
    if args.replay:
        out = out.with_name(out.name + "-replay")
    total = cfg.queries_per_run
    import torch

    torch.set_num_threads(1)
    locks = [lock.acquire() for lock in session_locks(spec, log_path, out, args.replay)]
    remove_stale_temps(out)
    log = None
    try:
        log = ComparisonLog(log_path, create=not args.replay, settings=session_settings(cfg, spec))
        log.check_runs([spec.run])
        if args.replay:
            return _replay(Algorithm2, log, spec, cfg, out)
        if log.count():  # a resumed session trains on no answer whose chain does not verify
            log.verify()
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
        hint = " (--replay needs the finished session: run it without --replay first)" if (
            args.replay and "no answer" in str(exc)) else ""
        raise LogError(f"{exc}{hint}") from None
    finally:
        if log is not None:
            log.close()
        for lock in locks:
            lock.release()


def _replay(Algorithm2, log: ComparisonLog, spec: RunSpec, cfg: HitlConfig, out: Path) -> int:
    """Retrain the run from its logged answers, every iteration, whatever ``out`` already holds:
    the log's chain is verified and every answer checked against the images it is asked for."""
    n = log.count(spec.run)
    if n == 0:
        old = [r for r in log.runs() if r.startswith(f"{spec.user}/{spec.numeral}/seed")]
        why = ("; runs named user/numeral/seed<N> come from an earlier version, whose seeds this one does not "
               "retrace: such a log can be read, not replayed" if old else "")
        raise LogError(f"{log.path} holds no answers of run {spec.run}; it has: {', '.join(log.runs()) or 'none'}{why}")
    replay = ReplaySource(log, name=spec.user)  # verifies the whole chain first
    print(f"replaying {n} answers of {spec.run} from {log.path} (the chain is intact; nobody is asked) ...", flush=True)
    algo = Algorithm2([spec], {spec.user: replay}, cfg)  # no out_dir: no checkpoint is loaded, nothing skipped
    algo.train()
    algo.save_checkpoint(out / "checkpoint.pt")
    samples = _samples_png(algo, out / "samples.png")
    print(f"retrained from the log: checkpoint {out / 'checkpoint.pt'}, samples {samples}")
    algo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

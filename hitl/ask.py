"""A real person at the terminal: the human feedback source (DESIGN decision 5).

Paper 000 showed its participants two written numerals in a window with four buttons, "Left
one", "Right one", "Both" and "Neither" (Fig. 4).  Here the window is the terminal:
:class:`TerminalSource` draws the pair side by side with Unicode half blocks (``▀``: one
character cell holds two square pixels, the upper one in the foreground grey, the lower one in
the background grey), in 24-bit or 256-colour greys, dark ink on a white board as the camera sees
it; a terminal without colour (``TERM=dumb``, ``NO_COLOR`` set, output not a terminal) gets an
ASCII ramp of the same size.  One key per answer:

    l or <-   Left one (mu = 1)        u   undo the last answer of this round
    r or ->   Right one (mu = 0)       s   save the pair as a PNG (for an image viewer)
    b         Both (mu = 0.5)          h ? help
    n         Neither (pair dropped)   q   quit; the next session resumes at the next pair

Keys are read one at a time in cbreak mode (``termios``/``tty``); when stdin is not a terminal
the source reads one answer per line instead (``l``, ``left``, ...).  Other keys are ignored with
a hint and count for nothing; keys typed while the learner trains, before a pair is on screen,
are discarded, so no key answers a pair nobody has seen.

Every answer is committed to the comparison log the moment its key is pressed (the source
``logs_itself``; :class:`hitl.log.LoggedSource` hands it the log and records nothing twice).
Quitting, Ctrl-C, a closed terminal or a SIGKILL lose nothing: the next session retraces the
training deterministically and asks from the first pair the log does not hold.

Undo works within the current round (the K pairs of one iteration of Algorithm 2): it deletes
the round's last committed answer from the log and asks that pair again, also when the answer
was given before a restart.  The answers of a finished round have already trained the
preference network H, and G has taken steps on H's rewards since, so they stay as given; the
prompt says so when undo is pressed at the first pair of a round.

``python -m hitl.ask --user Ada --numeral 3 --log runs/ada.sqlite`` runs Algorithm 2 (paper
defaults ``T=800, H=500, S=10, K=10``: 290 answers) for that one user and numeral with the
person as the source; ``--T 60 --H 20 --S 4 --K 5`` etc. for a short session; ``--replay``
retrains from the log without asking anyone (:class:`hitl.log.ReplaySource`).
"""
from __future__ import annotations

import argparse
import os
import re
import select
import shlex
import shutil
import sys
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from hitl.feedback import Answer, Query
from hitl.log import ComparisonLog, LogError, quantize


class SessionQuit(SystemExit):
    """The person stopped the session (q, Ctrl-C, end of input).  A ``SystemExit``: uncaught it
    ends the program with its message (exit status 1: not finished), and no ``except
    Exception`` on the way swallows it.  Every answer given is already in the log."""

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


# -- rendering ---------------------------------------------------------------------------------
RAMP = " .:-=+*#%@"  # no-colour fallback: more ink, denser character
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
# xterm's 256-colour greys: 16 is black, 232..255 are 8, 18, ..., 238, 231 is white
_GREY256 = np.array([0] + [8 + 10 * i for i in range(24)] + [255])
_CODE256 = np.array([16] + [232 + i for i in range(24)] + [231])


def colour_mode(env=None, stream=None) -> str:
    """``"truecolor"``, ``"256"`` or ``"none"`` for this terminal (``NO_COLOR``: no-color.org)."""
    env = os.environ if env is None else env
    if env.get("NO_COLOR") or env.get("TERM", "dumb") in ("", "dumb"):
        return "none"
    if stream is not None and not (hasattr(stream, "isatty") and stream.isatty()):
        return "none"
    return "truecolor" if env.get("COLORTERM", "").lower() in ("truecolor", "24bit") else "256"


def grey_levels(image) -> np.ndarray:
    """The board as a person sees it: uint8 [28, 28], 255 = white board, 0 = full ink."""
    return (255 - np.round(quantize(image)[0] * 255)).astype(np.uint8)


def _upscale(image, scale: int) -> np.ndarray:
    g = grey_levels(image)
    return np.repeat(np.repeat(g, scale, 0), scale, 1)


def _sgr(kind: str, grey: int, mode: str) -> str:
    if mode == "truecolor":
        return f"\x1b[{38 if kind == 'fg' else 48};2;{grey};{grey};{grey}m"
    code = int(_CODE256[np.abs(_GREY256 - int(grey)).argmin()])
    return f"\x1b[{38 if kind == 'fg' else 48};5;{code}m"


def render_image(image, mode: str = "256", scale: int = 1) -> list[str]:
    """One 28x28 image as ``14 * scale`` lines of ``28 * scale`` character cells.  In colour each
    cell is ``▀`` with the upper pixel as foreground and the lower as background (square pixels);
    with ``mode="none"`` each cell is a character of :data:`RAMP` for the two pixels' mean ink."""
    g = _upscale(image, scale)
    top, bottom = g[0::2], g[1::2]
    lines = []
    if mode == "none":
        ink = 1.0 - (top.astype(np.float32) + bottom) / 510.0
        idx = np.round(ink * (len(RAMP) - 1)).astype(int)
        return ["".join(RAMP[i] for i in row) for row in idx]
    for t_row, b_row in zip(top, bottom):
        parts, fg, bg = [], None, None
        for t, b in zip(t_row, b_row):
            t, b = _sgr("fg", t, mode), _sgr("bg", b, mode)
            if t != fg:  # a colour is sent only when it changes
                parts.append(t)
                fg = t
            if b != bg:
                parts.append(b)
                bg = b
            parts.append("▀")
        lines.append("".join(parts) + "\x1b[0m")
    return lines


def visible_width(line: str) -> int:
    return len(_ANSI.sub("", line))


def render_pair(left, right, mode: str = "256", scale: int = 1, gap: int = 4) -> list[str]:
    """The two numerals side by side, ``gap`` blank cells apart."""
    return [a + " " * gap + b for a, b in zip(render_image(left, mode, scale), render_image(right, mode, scale))]


def pair_image(left, right, zoom: int = 8, gap: int = 16) -> np.ndarray:
    """The pair as one uint8 picture for an image viewer: the two boards, ``zoom`` times enlarged,
    on a grey frame, with "left" and "right" written under them."""
    size, border, band = 28 * zoom, gap, 28
    canvas = np.full((border + size + band, 2 * size + gap + 2 * border), 160, np.uint8)
    for j, img in enumerate((left, right)):
        x0 = border + j * (size + gap)
        canvas[border:border + size, x0:x0 + size] = _upscale(img, zoom)
        cv2.putText(canvas, ("left", "right")[j], (x0 + size // 2 - 30, border + size + 21),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.7, 0, 1, cv2.LINE_AA)
    return canvas


def save_pair_png(query: Query, folder: str | Path, zoom: int = 8) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{query.run.replace('/', '_') or 'pair'}_i{query.iteration}_k{query.index}.png"
    if not cv2.imwrite(str(path), pair_image(query.left, query.right, zoom)):
        raise OSError(f"could not write {path}")
    return path


# -- reading keys --------------------------------------------------------------------------------
_ARROWS = {b"\x1b[D": "left-arrow", b"\x1bOD": "left-arrow", b"\x1b[C": "right-arrow", b"\x1bOC": "right-arrow",
           b"\x1b[A": "up-arrow", b"\x1b[B": "down-arrow"}
_KEYS = {"l": Answer.LEFT, "left-arrow": Answer.LEFT, "r": Answer.RIGHT, "right-arrow": Answer.RIGHT,
         "b": Answer.BOTH, "n": Answer.NEITHER, "u": "undo", "h": "help", "?": "help", "s": "save",
         "q": "quit", "\x03": "quit", "\x04": "quit", "<eof>": "quit"}
_WORDS = {"left": "l", "right": "r", "both": "b", "neither": "n", "undo": "u", "help": "h", "save": "s",
          "quit": "q", "exit": "q"}


class _Keys:
    """One key at a time from a terminal in cbreak mode (restored on exit), or one line at a time
    from anything else.  Returns a key name: a character, ``"left-arrow"``..., or ``"<eof>"`` at the
    end of input (a closed terminal)."""

    def __init__(self, stream):
        self.stream = stream
        try:
            self.fd = stream.fileno()
            self.tty = os.isatty(self.fd)
        except (AttributeError, OSError, ValueError):
            self.fd, self.tty = None, False
        self.saved = None

    def __enter__(self):
        if self.tty:
            import termios
            import tty

            self.saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)  # no echo, no line buffering; Ctrl-C still interrupts
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            import termios

            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)
            except termios.error:  # the terminal is gone
                pass
            self.saved = None

    def read(self) -> str:
        if not self.tty:
            line = self.stream.readline()
            if not line:
                return "<eof>"
            word = line.strip()
            word = _WORDS.get(word.lower(), word)
            return _ARROWS.get(word.encode(), word.lower() if len(word) == 1 else word)
        try:
            b = os.read(self.fd, 1)
        except OSError:  # EIO: the terminal was closed
            return "<eof>"
        if not b:
            return "<eof>"
        if b == b"\x1b":  # an escape sequence (arrow keys) arrives in one burst
            while len(b) < 8 and select.select([self.fd], [], [], 0.05)[0]:
                b += os.read(self.fd, 1)
                if len(b) >= 3 and b[-1:].isalpha():
                    break
            return _ARROWS.get(b, repr(b.decode(errors="replace"))[1:-1])
        if b and b[0] >= 0xC0:  # the rest of a UTF-8 character
            more = 1 if b[0] < 0xE0 else 2 if b[0] < 0xF0 else 3
            b += os.read(self.fd, more)
        return b.decode(errors="replace").lower() if b.isascii() else b.decode(errors="replace")


# -- the feedback source ---------------------------------------------------------------------------
HELP = """\
Left one: the left numeral is better (mu = 1); Right one: the right (mu = 0);
Both: equally good (mu = 0.5); Neither: none acceptable, the pair is dropped.
u deletes this round's last answer from the log and asks it again; earlier
rounds have already trained the preference network H and stay as given.
s saves the pair as a PNG; q quits (all is saved: run it again to resume)."""


class TerminalSource:
    """A person answering pair comparisons at this terminal (a :class:`hitl.feedback.FeedbackSource`).

    ``total`` is the number of answers the session will ask and ``runs`` the runs it trains
    (both for the progress line "answer 37 of 290", counted from the log); ``colour`` is
    ``"auto"``, ``"truecolor"``, ``"256"`` or ``"none"``; ``scale`` an integer or ``"auto"`` (as large
    as the terminal allows); ``save_dir`` where ``s`` writes PNGs.  Without a log (not wrapped
    by :class:`hitl.log.LoggedSource`, no ``log=``) answers live in memory only."""

    kind = "human"
    logs_itself = True  # commits each answer the moment it is given (see hitl.log.LoggedSource)

    def __init__(self, name: str, log: ComparisonLog | None = None, total: int | None = None,
                 runs: Sequence[str] | None = None, colour: str = "auto", scale: int | str = "auto",
                 save_dir: str | Path = "pairs", stdin=None, stdout=None, resume_command: str | None = None):
        if not name or not str(name).strip():
            raise ValueError("a person needs a name: it is stored with every answer")
        self.name = str(name).strip()
        self.log, self.total = log, total
        self.runs = set(runs or ())
        self.stdin = stdin if stdin is not None else sys.stdin
        self.stdout = stdout if stdout is not None else sys.stdout
        if colour not in ("auto", "truecolor", "256", "none"):
            raise ValueError(f"colour must be auto, truecolor, 256 or none; got {colour!r}")
        self.mode = colour_mode(stream=self.stdout) if colour == "auto" else colour
        if scale != "auto" and (not str(scale).isdigit() or int(scale) < 1):
            raise ValueError(f"scale must be a positive integer or 'auto'; got {scale!r}")
        self.scale = scale if scale == "auto" else int(scale)
        self.save_dir = Path(save_dir)
        self.resume_command = resume_command or shlex.join(getattr(sys, "orig_argv", sys.argv))
        self.asked = 0  # answers typed in this session (undone ones included)
        self._in_memory = 0

    def attach_log(self, log: ComparisonLog) -> None:
        """Called by :class:`hitl.log.LoggedSource`: commit to and resume from this log."""
        self.log = log

    # -- the log --------------------------------------------------------------------------
    def _logged(self, q: Query):
        """(row id, answer) of a query answered before, checking it is the same pair."""
        if self.log is None:
            return None
        row = self.log.lookup(q.run, q.iteration, q.index)
        if row is None:
            return None
        if not (np.array_equal(row.left, quantize(q.left)) and np.array_equal(row.right, quantize(q.right))):
            raise LogError(f"{self.log.path} holds another pair for run {q.run!r}, iteration {q.iteration}, "
                           f"pair {q.index}: the settings changed since it was answered. Use the same "
                           "settings (and seed) to resume, or another log for a new session")
        return row.id, row.answer

    def _commit(self, q: Query, a: Answer):
        self.asked += 1
        if self.log is None:
            self._in_memory += 1
            return None
        return self.log.record(q, a, self.kind, q.extra.get("left_traj"), q.extra.get("right_traj"))

    def _remove(self, row_id):
        if self.log is None:
            self._in_memory -= 1
        else:
            self.log.delete(row_id)

    def done(self) -> int:
        """Answers given so far in this session's runs (from the log: survives restarts)."""
        if self.log is None:
            return self._in_memory
        return sum(self.log.count(r) for r in sorted(self.runs))

    # -- the prompt -----------------------------------------------------------------------------
    def _scale(self) -> int:
        if self.scale != "auto":
            return self.scale
        cols, rows = shutil.get_terminal_size((80, 24))
        s = 1
        while s < 4 and 2 * 28 * (s + 1) + 4 <= cols and 14 * (s + 1) + 10 <= rows:
            s += 1
        return s

    def _progress(self) -> str:
        n = self.done() + 1
        return f"answer {n} of {self.total}" if self.total else f"answer {n}"

    def screen(self, q: Query, pairs_in_round: int, message: str = "") -> str:
        """The whole prompt for one pair, as text."""
        plain = self.mode == "none"
        s = self._scale()
        dot, la, ra = (" | ", "<-", "->") if plain else (" · ", "←", "→")
        width = 28 * s
        head = dot.join([self.name, f"numeral {q.numeral}", self._progress(),
                         f"iteration {q.iteration}, pair {q.index + 1} of {pairs_in_round}"])
        lines = [head, "Left one".center(width) + "    " + "Right one".center(width)]
        lines += render_pair(q.left, q.right, self.mode, s)
        lines += ["", *(message.splitlines() if message else []),
                  f"Which {q.numeral} do you prefer?  l/{la} left   r/{ra} right   b both   n neither",
                  "    u undo   s save PNG   h help   q quit"]
        clear = "" if plain else "\x1b[H\x1b[2J"
        rule = ("\n" + "-" * min(2 * width + 4, 78) + "\n") if plain else ""
        prompt = "" if _Keys(self.stdin).tty else "answer (l, r, b, n; u, s, h, q) and Enter: "
        if prompt:
            return clear + rule + "\n".join(lines) + "\n" + prompt
        return clear + rule + "\n".join(lines)  # the cursor stays on the last line: 24 rows suffice

    def _write(self, text: str):
        self.stdout.write(text)
        self.stdout.flush()

    def answer(self, query: Query) -> Answer:
        return self.answer_batch([query])[0]

    def answer_batch(self, queries: Sequence[Query]) -> list[Answer]:
        """One round of Algorithm 1: ask every pair the log does not hold yet, in order."""
        queries = list(queries)
        if not queries:
            return []
        self.runs.update(q.run for q in queries)
        rows = [self._logged(q) for q in queries]
        per_run = {r: sum(q.run == r for q in queries) for r in {q.run for q in queries}}
        message = ""
        if None in rows:
            with _Keys(self.stdin) as keys:
                try:
                    while None in rows:
                        j = rows.index(None)
                        q = queries[j]
                        self._write(self.screen(q, per_run[q.run], message))
                        message = self._handle(keys.read(), j, queries, rows)
                except KeyboardInterrupt:
                    raise SessionQuit(self._quit_message("interrupted")) from None
            self._write(f"\n{message}\nround done: the preference network H trains on these answers; "
                        "the next pairs follow\n")
        return [r[1] for r in rows]

    def _handle(self, key: str, j: int, queries: list[Query], rows: list) -> str:
        """Act on one key at pair ``j`` of the round; returns the message for the next screen."""
        action = _KEYS.get(key)
        q = queries[j]
        if isinstance(action, Answer):
            n = self.done() + 1
            rows[j] = (self._commit(q, action), action)
            what = {Answer.LEFT: "Left one (mu = 1)", Answer.RIGHT: "Right one (mu = 0)",
                    Answer.BOTH: "Both (mu = 0.5)", Answer.NEITHER: "Neither (the pair is dropped)"}[action]
            return f"saved answer {n}: {what}"
        if action == "undo":
            if j == 0:
                return ("nothing to undo in this round: the answers of earlier rounds have already "
                        "trained the preference network H and stay as given")
            n = self.done()
            row_id, was = rows[j - 1]
            self._remove(row_id)
            rows[j - 1] = None
            return f"undone: answer {n} ({was.value}) is deleted from the log; answer this pair again"
        if action == "help":
            return HELP
        if action == "save":
            return f"saved the pair to {save_pair_png(q, self.save_dir)}"
        if action == "quit":
            why = {"<eof>": "end of input", "\x04": "Ctrl-D", "\x03": "Ctrl-C"}.get(key, "you pressed q")
            raise SessionQuit(self._quit_message(why))
        shown = repr(key) if key else "an empty line"
        return f"{shown} is not a key here; nothing was recorded.  l r b n answer, u undo, h help, q quit"

    def _quit_message(self, why: str) -> str:
        where = f"saved in {self.log.path}" if self.log is not None else "not saved (no log)"
        n = self.done()
        nxt = f"answer {n + 1} of {self.total}" if self.total else f"answer {n + 1}"
        return (f"\nsession stopped ({why}). {n} answers of {self.name} are {where}; nothing is lost.\n"
                f"To resume at {nxt}, run the same command again:\n  {self.resume_command}")


# -- python -m hitl.ask ------------------------------------------------------------------------------
def _samples_png(algo, path: Path, n: int = 16) -> Path:
    images, _ = algo.sample(n, seed=0)
    tiles = [_upscale(x, 4) for x in images[0].numpy()]
    rows = [np.hstack(tiles[i:i + 4]) for i in range(0, n, 4)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))
    return path


def main(argv=None) -> int:
    from hitl.config import HitlConfig
    from sim.config import ConfigError, add_dataclass_args, resolve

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
    from hitl.log import ReplaySource
    from hitl.train import Algorithm2, RunSpec

    log_path = Path(args.log)
    out = Path(args.out) if args.out else log_path.with_suffix("")
    spec = RunSpec(run=f"{args.user.strip()}/{args.numeral}/seed{args.run_seed}", numeral=args.numeral,
                   user=args.user.strip(), seed=args.run_seed)
    total = cfg.queries_per_run
    import torch

    torch.set_num_threads(1)
    log = None
    try:
        log = ComparisonLog(log_path, create=not args.replay)
        if args.replay:
            n = log.count(spec.run)
            if n == 0:
                ap.exit(2, f"{log_path} holds no answers of run {spec.run}; it has: "
                           f"{', '.join(log.runs()) or 'none'}\n")
            replay_out = out.with_name(out.name + "-replay")
            print(f"replaying {n} answers of {spec.run} from {log_path} (nobody is asked) ...", flush=True)
            algo = Algorithm2([spec], {spec.user: ReplaySource(log, name=spec.user)}, cfg, out_dir=replay_out)
            algo.train()
            print(f"retrained from the log: checkpoint {replay_out / 'checkpoint.pt'}, samples "
                  f"{_samples_png(algo, replay_out / 'samples.png')}")
            algo.close()
            return 0
        source = TerminalSource(spec.user, total=total, runs=[spec.run], colour=args.color, scale=args.scale,
                                save_dir=args.png_dir or out / "pairs")
        algo = Algorithm2([spec], {spec.user: source}, cfg, log=log, out_dir=out)
        done = source.done()
        print(f"{spec.user}, numeral {spec.numeral}: {total} pair comparisons (T={cfg.T}, H={cfg.H}, S={cfg.S}, "
              f"K={cfg.K}); {done} already answered in {log_path}.\nEach answer is saved the moment you press "
              "its key; q quits and the same command resumes. Training to the first pair ...", flush=True)
        try:
            algo.train()
        except KeyboardInterrupt:
            raise SessionQuit(source._quit_message("interrupted")) from None
        print(f"\ndone: all {source.done()} answers of {spec.run} are in {log_path}; checkpoint in {out}.\n"
              f"Writing trained on your answers: {_samples_png(algo, out / 'samples.png')}\n"
              f"Retrain from these answers without asking: python -m hitl.ask --replay --user {shlex.quote(spec.user)} "
              f"--numeral {spec.numeral} --log {shlex.quote(str(log_path))} (same settings)")
        algo.close()
        return 0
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

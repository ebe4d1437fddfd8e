"""A real person at the terminal: the human feedback source (DESIGN decision 5).

:class:`TerminalSource` shows each pair (``hitl.terminal_view``) and reads one key per answer
(``hitl.keys``).  It answers a round of Algorithm 1 (the K pairs of one iteration) as a stream
of events (``hitl.feedback.Given`` / ``Retracted``, see ``answer_round``): each answer leaves
the source the moment its key is pressed, and whoever wraps the source decides what to do with
it.  Wrapped by the comparison log (``hitl.log.LoggedSource``), every answer is committed as
its key is pressed; quitting, Ctrl-C, a closed terminal or a SIGKILL lose nothing, and the next
session retraces the training deterministically and asks from the first pair the log does not
hold.  The source itself knows nothing of a log.

Undo works within the current round: it takes back the round's last answer (also one given
before a restart, which the wrapper passes in as ``given``) and asks that pair again.  The
answers of a finished round have already trained the preference network H, and G has taken
steps on H's rewards since, so they stay as given; the prompt says so when undo is pressed at
the first pair of a round.

The progress line ("answer 37 of 290") comes from the queries themselves (``Query.number`` and
``Query.total``, which the learner fills in), so it survives restarts.
"""
from __future__ import annotations

import shlex
import shutil
import sys
from pathlib import Path
from typing import Iterator, Sequence

from hitl.feedback import Answer, Given, Query, Retracted, answers_of_round, check_user_name
from hitl.keys import KEYS, KeyReader
from hitl.terminal_view import colour_mode, render_pair, save_pair_png

HELP = """\
Left one: the left numeral is better (mu = 1); Right one: the right (mu = 0);
Both: equally good (mu = 0.5); Neither: none acceptable, the pair is dropped.
u takes back this round's last answer and asks it again; earlier rounds
have already trained the preference network H and stay as given.
s saves the pair as a PNG; q quits (all is saved: run it again to resume)."""

_SAID = {Answer.LEFT: "Left one (mu = 1)", Answer.RIGHT: "Right one (mu = 0)", Answer.BOTH: "Both (mu = 0.5)",
         Answer.NEITHER: "Neither (the pair is dropped)"}


class SessionQuit(SystemExit):
    """The person stopped the session (q, Ctrl-C, end of input).  A ``SystemExit``: uncaught it
    ends the program with its message (exit status 1: not finished), and no ``except
    Exception`` on the way swallows it.  ``where`` says where the answers are kept; the layer
    that keeps them (e.g. the command line that opened the log) fills it in with
    :meth:`kept_in`."""

    def __init__(self, why: str, user: str, answered: int, total: int, command: str, where: str = ""):
        self.why, self.user, self.answered, self.total, self.command, self.where = (
            why, user, int(answered), int(total), command, where)
        super().__init__(self.message)

    @property
    def message(self) -> str:
        kept = f"saved in {self.where}" if self.where else "kept"
        nxt = f"answer {self.answered + 1} of {self.total}" if self.total else f"answer {self.answered + 1}"
        return (f"\nsession stopped ({self.why}). {self.answered} answers of {self.user} are {kept}; nothing is "
                f"lost.\nTo resume at {nxt}, run the same command again:\n  {self.command}")

    def kept_in(self, where) -> "SessionQuit":
        return SessionQuit(self.why, self.user, self.answered, self.total, self.command, str(where))


class TerminalSource:
    """A person answering pair comparisons at this terminal (a :class:`hitl.feedback.FeedbackSource`
    that answers rounds interactively, ``answer_round``).

    ``colour`` is ``"auto"``, ``"truecolor"``, ``"256"`` or ``"none"``; ``scale`` an integer or
    ``"auto"`` (as large as the terminal allows); ``save_dir`` where ``s`` writes PNGs;
    ``resume_command`` the command shown when the person quits (default: this process's)."""

    kind = "human"

    def __init__(self, name: str, colour: str = "auto", scale: int | str = "auto",
                 save_dir: str | Path = "pairs", stdin=None, stdout=None, resume_command: str | None = None):
        self.name = check_user_name(name)  # stored with every answer and shown on this terminal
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
        self.answered = 0  # answers standing from this session (undone ones taken off): progress of unnumbered pairs

    # -- the prompt -----------------------------------------------------------------------------
    def _scale(self) -> int:
        if self.scale != "auto":
            return self.scale
        cols, rows = shutil.get_terminal_size((80, 24))
        s = 1
        while s < 4 and 2 * 28 * (s + 1) + 4 <= cols and 14 * (s + 1) + 10 <= rows:
            s += 1
        return s

    def _number(self, q: Query) -> int:
        """The pair's place among the answers: the learner's numbering, or this session's count."""
        return q.number or self.answered + 1

    def _progress(self, q: Query) -> str:
        n = self._number(q)
        return f"answer {n} of {q.total}" if q.total else f"answer {n}"

    def screen(self, q: Query, pairs_in_round: int, message: str = "") -> str:
        """The whole prompt for one pair, as text."""
        plain = self.mode == "none"
        s = self._scale()
        dot, la, ra = (" | ", "<-", "->") if plain else (" · ", "←", "→")
        width = 28 * s
        head = dot.join([self.name, f"numeral {q.numeral}", self._progress(q),
                         f"iteration {q.iteration}, pair {q.index + 1} of {pairs_in_round}"])
        lines = [head, "Left one".center(width) + "    " + "Right one".center(width)]
        lines += render_pair(q.left, q.right, self.mode, s)
        lines += ["", *(message.splitlines() if message else []),
                  f"Which {q.numeral} do you prefer?  l/{la} left   r/{ra} right   b both   n neither",
                  "    u undo   s save PNG   h help   q quit"]
        clear = "" if plain else "\x1b[H\x1b[2J"
        rule = ("\n" + "-" * min(2 * width + 4, 78) + "\n") if plain else ""
        prompt = "" if KeyReader(self.stdin).tty else "answer (l, r, b, n; u, s, h, q) and Enter: "
        if prompt:
            return clear + rule + "\n".join(lines) + "\n" + prompt
        return clear + rule + "\n".join(lines)  # the cursor stays on the last line: 24 rows suffice

    def _write(self, text: str):
        self.stdout.write(text)
        self.stdout.flush()

    # -- answering --------------------------------------------------------------------------------
    def answer(self, query: Query) -> Answer:
        return answers_of_round(self.answer_round([query], [None]), [None])[0]

    def answer_round(self, queries: Sequence[Query], given: Sequence[Answer | None]) -> Iterator[Given | Retracted]:
        """One round of Algorithm 1: ask every pair without an answer, in order, yielding each
        answer (and each undo) the moment its key is pressed."""
        queries, answers = list(queries), list(given)
        if None not in answers:
            return
        per_run = {r: sum(q.run == r for q in queries) for r in {q.run for q in queries}}
        message = ""
        with KeyReader(self.stdin) as keys:
            try:
                while None in answers:
                    j = answers.index(None)
                    q = queries[j]
                    self._write(self.screen(q, per_run[q.run], message))
                    key = keys.read()
                    action = KEYS.get(key)
                    if isinstance(action, Answer):
                        message = f"saved answer {self._number(q)}: {_SAID[action]}"
                        answers[j] = action
                        self.answered += 1
                        yield Given(j, action)
                    elif action == "undo" and j > 0:
                        was, answers[j - 1] = answers[j - 1], None
                        self.answered = max(self.answered - 1, 0)
                        message = (f"undone: answer {self._number(queries[j - 1])} ({was.value}) is taken back; "
                                   "answer this pair again")
                        yield Retracted(j - 1)
                    else:
                        message = self._other_key(key, action, q)
            except KeyboardInterrupt:
                raise self._quit("interrupted", queries[answers.index(None)]) from None
        self._write(f"\n{message}\nround done: the preference network H trains on these answers; "
                    "the next pairs follow\n")

    def _other_key(self, key: str, action, q: Query) -> str:
        """A key that answers nothing: undo at a round's first pair, help, save, quit, or a stray key."""
        if action == "undo":
            return ("nothing to undo in this round: the answers of earlier rounds have already "
                    "trained the preference network H and stay as given")
        if action == "help":
            return HELP
        if action == "save":
            return f"saved the pair to {save_pair_png(q, self.save_dir)}"
        if action == "quit":
            why = {"<eof>": "end of input", "\x04": "Ctrl-D", "\x03": "Ctrl-C"}.get(key, "you pressed q")
            raise self._quit(why, q)
        shown = repr(key) if key else "an empty line"
        return f"{shown} is not a key here; nothing was recorded.  l r b n answer, u undo, h help, q quit"

    def _quit(self, why: str, pending: Query) -> SessionQuit:
        return SessionQuit(why, self.name, self._number(pending) - 1, pending.total, self.resume_command)

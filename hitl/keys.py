"""Reading a person's keys: one key at a time from a terminal in cbreak mode, or one line at a
time when stdin is not a terminal (a pipe, a test), and what each key means.

    l or <-   Left one (mu = 1)        u   undo the last answer of this round
    r or ->   Right one (mu = 0)       s   save the pair as a PNG (for an image viewer)
    b         Both (mu = 0.5)          h ? help
    n         Neither (pair dropped)   q   quit; the next session resumes at the next pair

Keys typed while the learner trains, before a pair is on screen, are discarded
(entering cbreak mode, ``tty.setcbreak``, flushes them), so no key answers a pair nobody has seen.
"""
from __future__ import annotations

import os
import select

from hitl.feedback import Answer

ARROWS = {b"\x1b[D": "left-arrow", b"\x1bOD": "left-arrow", b"\x1b[C": "right-arrow", b"\x1bOC": "right-arrow",
           b"\x1b[A": "up-arrow", b"\x1b[B": "down-arrow"}
KEYS = {"l": Answer.LEFT, "left-arrow": Answer.LEFT, "r": Answer.RIGHT, "right-arrow": Answer.RIGHT,
         "b": Answer.BOTH, "n": Answer.NEITHER, "u": "undo", "h": "help", "?": "help", "s": "save",
         "q": "quit", "\x03": "quit", "\x04": "quit", "<eof>": "quit"}
WORDS = {"left": "l", "right": "r", "both": "b", "neither": "n", "undo": "u", "help": "h", "save": "s",
          "quit": "q", "exit": "q"}


class KeyReader:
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
            word = WORDS.get(word.lower(), word)
            return ARROWS.get(word.encode(), word.lower() if len(word) == 1 else word)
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
            return ARROWS.get(b, repr(b.decode(errors="replace"))[1:-1])
        if b and b[0] >= 0xC0:  # the rest of a UTF-8 character
            more = 1 if b[0] < 0xE0 else 2 if b[0] < 0xF0 else 3
            b += os.read(self.fd, more)
        return b.decode(errors="replace").lower() if b.isascii() else b.decode(errors="replace")

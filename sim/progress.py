"""What a person watching a long computation sees: live bars on a terminal, plain timestamped lines
without one (a log file, CI), or nothing (``--quiet``).

A neutral tool (like ``sim.config``): it reads nothing of what it reports, so showing progress
cannot change a computed number.  The mode is chosen once per display (:func:`display_mode`):

- ``"bar"``: the stream is a terminal: tqdm bars, redrawn in place;
- ``"lines"``: the stream is not a terminal: one line per event, ``YYYY-MM-DD HH:MM:SS text``,
  never a carriage return or an escape sequence, so a log file reads line by line;
- ``"quiet"``: nothing.
"""
from __future__ import annotations

import re
import sys
import time
from typing import TextIO

MODES = ("bar", "lines", "quiet")
_ESCAPE = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")  # a terminal's control sequence (ECMA-48 CSI)


def display_mode(quiet: bool = False, stream: TextIO | None = None) -> str:
    """``"quiet"`` if asked, else ``"bar"`` on a terminal and ``"lines"`` anywhere else."""
    if quiet:
        return "quiet"
    stream = sys.stderr if stream is None else stream
    try:
        return "bar" if stream.isatty() else "lines"
    except (AttributeError, ValueError):  # a closed or file-like stream without isatty
        return "lines"


def duration(seconds: float | None) -> str:
    """``3725`` -> ``"1 h 02 min"``, ``125`` -> ``"2 min 05 s"``, ``None`` -> ``"?"``."""
    if seconds is None or seconds != seconds or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


def stamp_line(text: str, stream: TextIO | None = None, now: float | None = None) -> str:
    """Write ``text`` as one timestamped line (local time, to the second); returns the line.
    Escape sequences, carriage returns and line breaks in ``text`` are dropped: a log stays plain."""
    stream = sys.stderr if stream is None else stream
    clean = "".join(ch for ch in _ESCAPE.sub("", text) if ch not in "\r\x1b\n")
    line = f"{time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(now))} {clean}"
    stream.write(line + "\n")
    stream.flush()
    return line


class Phase:
    """The progress of one named phase of ``total`` steps (evaluation, report): a bar on a
    terminal, a line per stage without one (``"lines"``), nothing when ``"quiet"``.

    ``phase.stage("features", steps)`` names what is being done; ``phase.advance(n)`` counts
    steps done.  In ``"lines"`` mode each stage prints one line with the phase's share done and
    its time so far, and :meth:`close` prints the phase's total time."""

    def __init__(self, name: str, total: int, mode: str = "lines", stream: TextIO | None = None,
                 position: int | None = None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
        self.name, self.total, self.mode = name, max(int(total), 1), mode
        self.stream = sys.stderr if stream is None else stream
        self.done, self.t0, self.current = 0, time.time(), ""
        self.bar = None
        if mode == "bar":
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=name, file=self.stream, position=position, leave=True,
                            mininterval=0.5, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                                                        "[{elapsed}<{remaining}] {postfix}")

    def stage(self, what: str) -> None:
        self.current = what
        if self.bar is not None:
            self.bar.set_postfix_str(what, refresh=True)
        elif self.mode == "lines":
            stamp_line(f"{self.name}: {what} ({100 * self.done / self.total:.0f}% of the phase done, "
                       f"{duration(time.time() - self.t0)} so far)", self.stream)

    def advance(self, n: int = 1) -> None:
        self.done = min(self.done + n, self.total)
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.mode == "lines":
            stamp_line(f"{self.name}: done in {duration(time.time() - self.t0)}", self.stream)

    def __enter__(self) -> "Phase":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NoPhase(Phase):
    """A phase that shows nothing (the default of functions that take a phase)."""

    def __init__(self):
        super().__init__("", 1, "quiet")

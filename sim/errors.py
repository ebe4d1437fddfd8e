"""Errors the person running a command can fix, and the one way every command tells them.

A :class:`UserError` is a problem with what the command was given: an option, a config or panel
file, a comparison log, an output folder held by another run.  An :class:`OSError` is the
machine refusing a file: the disk is full, a folder stands where a file should, permission is
denied.  Every command of the lab (``python -m studies.ten_users``, ``python -m hitl.ask``,
``python -m hitl.log``, ``python -m oracles.panel``, ``python -m studies.clone``,
``python -m studies.rater_noise``) runs inside :func:`one_error_path`: either
kind ends the command with exit status 2 and one line on stderr that names the file, field or
option and what is allowed; the traceback is shown only with ``--debug``.  Anything else is a
bug in the lab and keeps its traceback.  :class:`Parser` gives argparse's own errors (an unknown
option, a missing one) the same one line.
"""
from __future__ import annotations

import argparse
import errno
import sys
from contextlib import contextmanager

EXIT_USAGE = 2  # argparse's status for a bad command line; the lab uses it for every UserError

# what the machine said, and what the person can do about it
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
_HINTS = {
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EROFS: "the file system is read-only",
    errno.EISDIR: "it is a folder, not a file",
    errno.ENOTDIR: "a file stands where a folder is needed",
    errno.EEXIST: "it already exists",
    errno.ENOENT: "no such file or folder",
}


class UserError(Exception):
    """A problem the person running the command can fix, told as one line (see module doc)."""


def printable(text: str) -> str:
    """``text`` on one line with every control character (newlines, terminal escape codes) shown
    escaped, so nothing read from a file can steer the terminal."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text).replace("\n", "; "))


def describe_os_error(exc: OSError) -> str:
    """One line for a file the machine refused, naming it and saying what to do."""
    where = exc.filename if exc.filename is not None else "a file"
    if exc.errno in _NO_SPACE:
        return (f"{where}: no space left on the disk ({exc.strerror}); nothing half-written was kept: "
                "free some space and run the same command again (every answer already saved is kept)")
    why = _HINTS.get(exc.errno, exc.strerror or str(exc))
    return f"{where}: {why}"


def message_of(exc: BaseException) -> str:
    return printable(describe_os_error(exc) if isinstance(exc, OSError) else str(exc))


class Stopped(Exception):
    """The command was asked to stop (SIGTERM), raised where its main thread stands."""


def _stop(signum, frame):
    raise Stopped()


@contextmanager
def one_error_path(prog: str, debug: bool = False, resumes: bool = False):
    """Run a command's body: a :class:`UserError` or :class:`OSError` ends it with exit status 2
    and one line ``PROG: error: MESSAGE`` (re-raised as it is with ``debug``).  SIGTERM (in the
    main thread) ends it with status 143 and one line; what was committed before it is kept
    (``resumes``: and the same command resumes from it)."""
    import signal
    import threading

    main = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGTERM, _stop) if main else None
    try:
        yield
    except (UserError, OSError) as exc:
        if debug:
            raise
        sys.stderr.write(f"{prog}: error: {message_of(exc)}\n")
        raise SystemExit(EXIT_USAGE) from None
    except Stopped:
        then = "; run the same command to resume" if resumes else ""
        sys.stderr.write(f"{prog}: stopped by SIGTERM: everything saved before it is kept{then}\n")
        raise SystemExit(128 + signal.SIGTERM) from None
    finally:
        if main:
            signal.signal(signal.SIGTERM, before)


class Parser(argparse.ArgumentParser):
    """An argument parser whose own errors are one line too (and that knows ``--debug``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)  # --user is not --users: an option is spelt whole
        super().__init__(*args, **kwargs)
        self.add_argument("--debug", action="store_true", help="show the traceback of an error")

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {printable(message)} (see --help)\n")

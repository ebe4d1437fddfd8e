"""Files the lab writes: owner-only, whole or not at all, and folders held by one process at a time.

* :func:`private_dir` creates a folder (and any missing parents) readable by its owner alone
  (0700): comparison logs hold participants' names and answers, checkpoints what they taught.
* :func:`write_atomic` replaces a file in one rename: the bytes go to a temp file beside it
  (``.NAME.tmp-PID``), are flushed to the disk and renamed over the file, so a reader sees the
  old file or the new one, never half of one.  If writing fails (the disk is full) the temp
  file is removed and the error raised; the old file stays.  ``private`` files are 0600.
* :func:`remove_stale_temps`: a process killed by SIGKILL cannot remove its temp file; the
  next process to hold the folder's lock does.
* :class:`Lock` is an exclusive lock (``flock``) on a lock file that names its holder, so a
  second start says who holds it.  The kernel drops the lock when its holder dies, however it
  dies: a crash never leaves a stale lock behind.
"""
from __future__ import annotations

import errno
import fcntl
import os
import shlex
import socket
import sys
import time
from contextlib import suppress
from pathlib import Path

from sim.errors import UserError, printable

TEMP_GLOB = ".*.tmp-*"  # write_atomic's temp files


def private_dir(path) -> Path:
    """``path`` as a folder, creating it and any missing parents with mode 0700 (existing
    folders keep their mode).  A file in the way raises :class:`NotADirectoryError`."""
    path = Path(path)
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(p))
    for folder in reversed(missing):
        with suppress(FileExistsError):  # another process made it meanwhile
            folder.mkdir(mode=0o700)
    return path


def temp_path(path) -> Path:
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_atomic(path, data: bytes, private: bool = False) -> Path:
    """Replace ``path`` by ``data`` in one rename (see module doc); ``private``: mode 0600."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600 if private else 0o666)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:  # a failed write names no file: name ours
            raise type(exc)(exc.errno, exc.strerror, str(path)) from None
        raise
    return path


def remove_stale_temps(folder) -> list[Path]:
    """Remove the temp files of killed writers under ``folder`` (call it holding its lock)."""
    gone = []
    for p in Path(folder).rglob(TEMP_GLOB):
        if p.is_file():
            p.unlink()
            gone.append(p)
    return gone


class Locked(UserError):
    """Another process holds the lock."""


def read_json_object(path: str | Path, what: str) -> dict:
    """A JSON file that holds an object, or a :class:`UserError` naming the file and saying it is
    not ``what`` (missing, not JSON, not an object)."""
    import json

    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: no such file ({what} was expected there)") from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise UserError(f"{path}: not {what} (not JSON)") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: not {what} (not a JSON object)")
    return data


class Refused(UserError, ValueError):
    """A file the lab will not use as it is: e.g. a checkpoint of other settings, or one that
    is not a checkpoint at all (told as one line naming it and what to do)."""


class Lock:
    """An exclusive lock on ``subject`` (an output folder, a person's session) through the lock
    file ``path``, held by ``what`` (e.g. "the study", "Ada's session of numeral 3").

    ``with Lock(path, what):`` or :meth:`acquire` / :meth:`release`.  The lock file says who
    holds it (what, pid, host, since when, the command), and a second :meth:`acquire` anywhere
    raises :class:`Locked` with that line and ``advice``; with ``wait`` it waits for the holder
    to release it instead (e.g. a second process that wants a cache entry the first is making)."""

    def __init__(self, path, what: str, subject: str | None = None,
                 advice: str = "wait for it to finish, or stop it", wait: bool = False):
        self.path, self.what, self.advice, self.wait = Path(path), what, advice, wait
        self.subject = subject if subject is not None else str(self.path.parent)
        self.fd: int | None = None

    def holder(self) -> str:
        command = shlex.join(getattr(sys, "orig_argv", sys.argv))
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime())
        return printable(f"{self.what}, pid {os.getpid()} on {socket.gethostname()} since {since}: {command[:300]}")

    def acquire(self) -> "Lock":
        private_dir(self.path.parent)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if self.wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            held_by = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise Locked(f"{self.subject} is in use by {printable(held_by)}; {self.advice}") from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, (self.holder() + "\n").encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "Lock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

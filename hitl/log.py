"""The comparison log (DESIGN decision 6): every answer, committed the moment it is given, bound to
what it answered and chained to the answers before it.

SQLite from the standard library in WAL mode with ``synchronous=FULL``: one row per answer, a
person's answers each committed as its key is pressed, so nothing a person answered is lost to
a crash, a SIGKILL or Ctrl-C (a synthetic source's round of K answers is committed in one
transaction before the learner uses any of it: it is reproducible, and one fsync per answer
was half the cost of a preference round).  A row holds who answered, which run, numeral,
iteration and pair (k), both images as 8-bit PNG (exactly what was shown: the learner trains
on the same quantised images, so a replay is bit-identical), the raw trajectories, the answer
and its mu, the source (oracle / human / replay), the time, and (``hitl.digests``):

* ``images``: the digest of its two images, and ``settings``: the digest of the settings it was
  given under (a study's identity, a session's ``HitlConfig`` and run; the settings themselves
  are kept once in the ``settings`` table).  ``ComparisonLog(path, settings=...)`` says under
  which settings this process asks and reuses answers;
* ``prev`` and ``hash``: the row's hash covers the previous row's hash and its own content, and
  the log's ``head`` (in ``meta``) is the last row's hash.  :meth:`ComparisonLog.verify` (and
  ``python -m hitl.log verify LOG``) walks the chain and names the first row that was edited,
  deleted, moved or cut off;
* ``seal`` (in ``meta``): the head under a keyed MAC with this user's key (:func:`log_key`), so
  that rows rewritten and re-chained by someone without the key are refused too.

The log is created readable by its owner alone (0600; its folder, if created, 0700).  A file
that is not a comparison log is refused untouched (not even switched to WAL).  A log of schema
version 1 (no digests, no chain) is refused with the command that upgrades it,
``python -m hitl.log migrate LOG`` (:func:`migrate_v1`, keeping the original beside it).

Sources built on the log, each wrapping from outside (no source needs to know it is logged):

* :class:`LoggedSource` wraps any feedback source: a query already in the log is answered from
  it (that is how an interrupted session resumes without asking again) only if the row's
  images digest is the query's and its settings digest this process's; otherwise the log is
  refused.  A new query is asked and committed before the learner sees it: a synthetic
  source's round in one transaction; an interactive source (``answer_round``, the terminal
  prompt) has each answer committed the moment it is given and each undo applied at once.
* :class:`ReplaySource` answers only from the log, after verifying the whole chain, and checks
  that the images and settings it is asked about are the logged ones: retraining from a log
  without asking anyone.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import sqlite3
import sys
import time
import uuid
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from hitl.digests import (CONTENT, UNRECORDED, canonical_json, genesis, image_to_png, images_digest, png_to_pixels,
                          pngs_digest, row_hash, settings_diff, settings_digest)
from hitl.feedback import Answer, FeedbackSource, Given, InteractiveSource, Query, answer_all
from sim.errors import Parser, UserError, one_error_path
from sim.files import private_dir

SCHEMA_VERSION = 2
APPLICATION = "writing-lab comparison log"
KEY_ENV = "WRITING_LAB_LOG_KEY"  # the file of the key that seals a log's head (default: log_key_path())


def log_key_path() -> Path:
    """Where the key that seals this user's logs lives: ``$WRITING_LAB_LOG_KEY``, else
    ``~/.config/writing-lab/log.key`` (owner-only, created on first use)."""
    return Path(os.environ.get(KEY_ENV) or Path.home() / ".config" / "writing-lab" / "log.key")


_KEYS: dict[Path, bytes] = {}  # read once per process and path: every commit seals with it


def log_key(create: bool) -> bytes | None:
    """This user's sealing key (32 random bytes); ``None`` where there is none and ``create`` is false."""
    path = log_key_path()
    if path in _KEYS:
        return _KEYS[path]
    try:
        key = path.read_bytes()
    except FileNotFoundError:
        if not create:
            return None
        private_dir(path.parent)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "wb") as fh:
                fh.write(secrets.token_bytes(32))
        except FileExistsError:  # another process made it meanwhile
            pass
        key = path.read_bytes()
    if len(key) < 16:
        raise LogError(f"{path}: not a log key (fewer than 16 bytes); remove it to have a new one made")
    _KEYS[path] = key
    return key


def seal(key: bytes, log_id: str, head: str, rows: int) -> str:
    """The keyed MAC of a log's head: HMAC-SHA256 over its id, head hash and row count."""
    return hmac.new(key, f"{log_id}:{head}:{rows}".encode(), hashlib.sha256).hexdigest()

_ANSWERS = """
CREATE TABLE IF NOT EXISTS answers (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run TEXT NOT NULL,
    user TEXT NOT NULL,
    numeral INTEGER NOT NULL,
    iteration INTEGER NOT NULL,
    k INTEGER NOT NULL,
    left_png BLOB NOT NULL,
    right_png BLOB NOT NULL,
    left_traj BLOB,
    right_traj BLOB,
    answer TEXT NOT NULL CHECK (answer IN ('left', 'right', 'both', 'neither')),
    mu REAL,
    source TEXT NOT NULL,
    answered_at REAL NOT NULL,
    extra TEXT,
    images TEXT NOT NULL,
    settings TEXT NOT NULL,
    prev TEXT NOT NULL,
    hash TEXT NOT NULL,
    UNIQUE (run, iteration, k)
);
CREATE INDEX IF NOT EXISTS answers_by_user ON answers (user, run);
CREATE TABLE IF NOT EXISTS settings (digest TEXT PRIMARY KEY, json TEXT NOT NULL);
"""
_SCHEMA = "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);" + _ANSWERS
# what a row stores, in order: the chained content (hitl.digests.CONTENT) and both PNGs
_STORED = CONTENT + ("left_png", "right_png")
# what says what was asked and answered (source, time, extra and the PNG encoding may differ)
_SAME = ("run", "user", "numeral", "iteration", "k", "images", "answer", "mu", "settings")


def _create(db: sqlite3.Connection, schema: str) -> None:
    """The schema's statements, one by one, inside the caller's transaction."""
    for statement in filter(str.strip, schema.split(";")):
        db.execute(statement)


class LogError(UserError, RuntimeError):
    """A log file that is corrupt, tampered with, foreign, of another schema version or study,
    or lacks an answer."""


def png_to_image(blob: bytes) -> np.ndarray:
    a = png_to_pixels(blob)
    if a is None:
        raise LogError("a logged image is not a 28x28 PNG: the log is corrupt")
    return (a.astype(np.float32) / 255)[None]


@dataclass
class LoggedAnswer:
    id: int
    run: str
    user: str
    numeral: int
    iteration: int
    k: int
    left: np.ndarray  # [1, 28, 28] float32, quantised
    right: np.ndarray
    answer: Answer
    mu: float | None
    source: str
    answered_at: float
    left_traj: np.ndarray | None
    right_traj: np.ndarray | None
    extra: dict
    images: str  # digest of both images (hitl.digests.images_digest)
    settings: str  # digest of the settings it was given under
    hash: str  # its link in the chain


@dataclass(frozen=True)
class Verified:
    """What :meth:`ComparisonLog.verify` found: ``rows`` answers, chained up to ``head``;
    ``seal``: how the head's keyed seal stood ("checked", or why it could not be)."""

    rows: int
    head: str
    seal: str = "checked"


def _traj_blob(t):
    return None if t is None else np.asarray(t, np.float32).tobytes()


def _traj_array(b):
    return None if b is None else np.frombuffer(b, np.float32).reshape(-1, 3).copy()


def _retry_locked(op, seconds: float = 30.0):
    """Run ``op``; while SQLite says the database is locked, wait a little and try again."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            return op()
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.02)


def _refusal(path: Path, exc: sqlite3.Error, doing: str) -> LogError:
    """One line for SQLite refusing a write: the disk full, the log locked, or else."""
    text = str(exc)
    if "full" in text or "disk I/O" in text:
        return LogError(f"{path}: no space left on the disk (SQLite: {text}): {doing} was not saved; free some "
                        "space and run the same command again (every answer saved before is kept)")
    if "locked" in text:
        return LogError(f"{path} is locked by another process writing it; {doing} was not saved")
    return LogError(f"{path}: {doing} failed: {text}")


class ComparisonLog:
    """SQLite comparison log.  ``ComparisonLog(path)`` creates or opens one; a file that is not
    a comparison log of this schema raises :class:`LogError` and is left untouched.

    ``settings``: the settings under which this process asks and reuses answers (JSON data);
    every answer it records carries their digest, and :class:`LoggedSource` reuses only the
    answers given under them."""

    def __init__(self, path: str | Path, create: bool = True, settings: Mapping | None = None):
        self.path = Path(path)
        self.settings = dict(settings or {})
        self.settings_json = canonical_json(self.settings)
        self.settings_digest = settings_digest(self.settings)
        self._head: str | None = None  # the chain's head while a write transaction is open
        self._settings_saved = False
        if self.path.is_dir():
            raise LogError(f"{self.path} is a folder, not a comparison log")
        if not self.path.exists():
            if not create:
                raise LogError(f"no comparison log at {self.path}")
            private_dir(self.path.parent)
            try:  # owner-only from the first byte: it holds participants' names and answers
                os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
            except FileExistsError:  # another process created it meanwhile
                pass
        elif self.path.stat().st_size > 0:
            self._check_header()
        try:
            self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        except sqlite3.Error as exc:
            raise LogError(f"{self.path}: cannot open it as a comparison log ({exc})") from None
        try:
            self._open()
        except sqlite3.DatabaseError as exc:
            self.db.close()
            raise LogError(f"{self.path}: not a usable comparison log ({exc})") from None
        except BaseException:
            self.db.close()
            raise

    def _empty(self) -> bool:
        return not self.db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]

    def _open(self):
        # Several processes may open a new log at once (the study's workers): the first to take
        # the write lock creates the schema, the others wait and then find it there.  An
        # existing file is only read until it proves to be a comparison log: a foreign database
        # is never written, not even switched to WAL.
        if self._empty():
            _retry_locked(lambda: self.db.execute("BEGIN IMMEDIATE"))
            try:
                if self._empty():
                    _create(self.db, _SCHEMA)
                    log_id = uuid.uuid4().hex
                    self.db.executemany("INSERT INTO meta VALUES (?, ?)", [
                        ("application", APPLICATION), ("schema_version", str(SCHEMA_VERSION)), ("log_id", log_id),
                        ("head", genesis(log_id)), ("rows", "0"),
                        ("seal", seal(log_key(create=True), log_id, genesis(log_id), 0))])
                self.db.execute("COMMIT")
            except BaseException:
                if self.db.in_transaction:
                    self.db.execute("ROLLBACK")
                raise
        self._check_meta()
        # Switching a new file to WAL can report "locked" without waiting: retry it.
        _retry_locked(lambda: self.db.execute("PRAGMA journal_mode=WAL"))
        self.db.execute("PRAGMA synchronous=FULL")
        bad = self.db.execute("PRAGMA quick_check").fetchone()[0]
        if bad != "ok":
            raise LogError(f"{self.path} is corrupt: {bad}")

    def _check_header(self):
        with open(self.path, "rb") as fh:
            head = fh.read(16)
        if head != b"SQLite format 3\x00":
            raise LogError(f"{self.path} is not a SQLite database (not a comparison log); refusing to touch it")

    def _meta(self) -> dict:
        return dict(self.db.execute("SELECT key, value FROM meta").fetchall())

    def _check_meta(self):
        try:
            meta = self._meta()
            self.db.execute("SELECT id FROM answers LIMIT 1").fetchall()
        except sqlite3.DatabaseError as exc:
            raise LogError(f"{self.path} is a SQLite database but not a comparison log ({exc})") from None
        if meta.get("application") != APPLICATION:
            raise LogError(f"{self.path} is a SQLite database of another application: {meta.get('application')!r}")
        if meta.get("schema_version") == "1":
            raise LogError(f"{self.path} is a comparison log of schema version 1, whose answers carry no image "
                           f"digests and no hash chain; upgrade it with: python -m hitl.log migrate {self.path} "
                           "(the original is kept beside it)")
        if meta.get("schema_version") != str(SCHEMA_VERSION):
            raise LogError(f"{self.path} has schema version {meta.get('schema_version')}; "
                           f"this code reads version {SCHEMA_VERSION}")

    # -- writing --------------------------------------------------------------------------
    @contextmanager
    def transaction(self):
        """Several records committed together (one fsync): for synthetic sources, whose answers
        are reproducible; a person's answers are committed one by one.  The chain's head moves
        with the rows, in the same transaction."""
        if self._head is not None:  # already inside one
            yield self
            return
        doing = "the answers of this transaction"
        try:
            _retry_locked(lambda: self.db.execute("BEGIN IMMEDIATE"))
            meta = self._meta()
            self._head, self._rows = meta["head"], int(meta["rows"])
            if not self._settings_saved:
                self.db.execute("INSERT OR IGNORE INTO settings VALUES (?, ?)",
                                (self.settings_digest, self.settings_json))
        except sqlite3.Error as exc:
            self._abort()
            raise _refusal(self.path, exc, doing) from None
        try:
            yield self
            self.db.executemany("UPDATE meta SET value = ? WHERE key = ?",
                                [(self._head, "head"), (str(self._rows), "rows")])
            # the head sealed with this user's key: an edit re-hashed without the key shows
            self.db.execute("INSERT OR REPLACE INTO meta VALUES ('seal', ?)",
                            (seal(log_key(create=True), meta["log_id"], self._head, self._rows),))
            self.db.execute("COMMIT")
            self._settings_saved = True
        except sqlite3.Error as exc:
            self._abort()
            raise _refusal(self.path, exc, doing) from None
        except BaseException:
            self._abort()
            raise
        finally:
            self._head = None

    def _abort(self):
        self._head = None
        if self.db.in_transaction:
            self.db.execute("ROLLBACK")

    def _append(self, row: dict) -> int:
        """Insert one row at the chain's head (inside :meth:`transaction`)."""
        digest = row_hash(self._head, row)
        cols = _STORED + ("prev", "hash")
        cur = self.db.execute(f"INSERT INTO answers ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                              [row[c] for c in _STORED] + [self._head, digest])
        self._head, self._rows = digest, self._rows + 1
        return int(cur.lastrowid)

    def record(self, query: Query, answer: Answer, source: str, left_traj=None, right_traj=None) -> int:
        """Commit one answer (durable when this returns, or when the enclosing transaction
        commits).  Returns the row id."""
        answer = Answer.parse(answer)
        extra = {k: v for k, v in query.extra.items() if isinstance(v, (int, float, str, bool))}
        row = dict(run=query.run, user=query.user, numeral=int(query.numeral), iteration=int(query.iteration),
                   k=int(query.index), images=images_digest(query.left, query.right), left_traj=_traj_blob(left_traj),
                   right_traj=_traj_blob(right_traj), answer=answer.value, mu=answer.mu, source=source,
                   answered_at=time.time(), extra=json.dumps(extra), settings=self.settings_digest,
                   left_png=image_to_png(query.left), right_png=image_to_png(query.right))
        with self.transaction():
            return self._append(row)

    def retract(self, row_id: int) -> None:
        """Take an answer back (a person's undo): delete its row and chain the rows written
        after it (another process's, at most) to the one before it."""
        with self.transaction():
            before = self.db.execute("SELECT hash FROM answers WHERE id < ? ORDER BY id DESC LIMIT 1",
                                     (int(row_id),)).fetchone()
            later = self.db.execute(f"SELECT id, {', '.join(CONTENT)} FROM answers WHERE id > ? ORDER BY id",
                                    (int(row_id),)).fetchall()
            if self.db.execute("DELETE FROM answers WHERE id = ?", (int(row_id),)).rowcount != 1:
                return
            self._rows -= 1
            prev = before[0] if before else genesis(self._meta()["log_id"])
            for r in later:
                digest = row_hash(prev, dict(zip(CONTENT, r[1:])))
                self.db.execute("UPDATE answers SET prev = ?, hash = ? WHERE id = ?", (prev, digest, r[0]))
                prev = digest
            self._head = prev

    # -- whose log: settings ------------------------------------------------------------------
    def settings_of(self, digest: str) -> dict:
        row = self.db.execute("SELECT json FROM settings WHERE digest = ?", (digest,)).fetchone()
        return json.loads(row[0]) if row else {}

    def _usable(self, digest: str) -> bool:
        return digest in (self.settings_digest, UNRECORDED)

    def _other_settings(self, where: str = "", args: Sequence = ()) -> tuple[str, str] | None:
        """(run, settings digest) of an answer given under settings other than this process's."""
        return self.db.execute(f"SELECT run, settings FROM answers WHERE settings NOT IN (?, ?) {where} LIMIT 1",
                               (self.settings_digest, UNRECORDED, *args)).fetchone()

    def check_runs(self, runs: Sequence[str]) -> None:
        """Refuse (before any work) a log in which one of ``runs`` was answered under other
        settings: resuming would pair those answers with this session's images."""
        runs = list(runs)
        for i in range(0, len(runs), 500):
            chunk = runs[i:i + 500]
            other = self._other_settings(f"AND run IN ({','.join('?' * len(chunk))})", chunk)
            if other is not None:
                raise LogError(f"{self.path} holds answers of run {other[0]} given under other settings "
                               f"({settings_diff(self.settings, self.settings_of(other[1]))}); use the same settings "
                               "to resume, or another log for a new session")

    def claim_for_study(self) -> None:
        """Make this the log of one study, the one of this process's settings; a log of another
        study (or holding answers given under other settings) raises :class:`LogError`."""
        with self.transaction():
            owner = self._meta().get("study")
            if owner is None:
                other = self._other_settings()
                owner = other[1] if other is not None else self.settings_digest
                if other is None:
                    self.db.execute("INSERT INTO meta VALUES ('study', ?)", (owner,))
        if owner != self.settings_digest:
            raise LogError(f"{self.path} is the log of another study "
                           f"({settings_diff(self.settings, self.settings_of(owner))}); use another --out, or "
                           "the settings of that study")

    # -- reading --------------------------------------------------------------------------
    _COLS = ("id, run, user, numeral, iteration, k, left_png, right_png, answer, mu, source, "
             "answered_at, left_traj, right_traj, extra, images, settings, hash")

    def _row(self, r) -> LoggedAnswer:
        return LoggedAnswer(r[0], r[1], r[2], r[3], r[4], r[5], png_to_image(r[6]), png_to_image(r[7]),
                            Answer(r[8]), r[9], r[10], r[11], _traj_array(r[12]), _traj_array(r[13]),
                            json.loads(r[14] or "{}"), r[15], r[16], r[17])

    def lookup(self, run: str, iteration: int, k: int) -> LoggedAnswer | None:
        r = self.db.execute(f"SELECT {self._COLS} FROM answers WHERE run=? AND iteration=? AND k=?",
                            (run, int(iteration), int(k))).fetchone()
        return None if r is None else self._row(r)

    def answers(self, run: str | None = None, user: str | None = None) -> list[LoggedAnswer]:
        sql, args = f"SELECT {self._COLS} FROM answers", []
        cond = []
        if run is not None:
            cond.append("run = ?")
            args.append(run)
        if user is not None:
            cond.append("user = ?")
            args.append(user)
        if cond:
            sql += " WHERE " + " AND ".join(cond)
        return [self._row(r) for r in self.db.execute(sql + " ORDER BY id", args)]

    def last(self, run: str | None = None, user: str | None = None) -> LoggedAnswer | None:
        rows = self.answers(run, user)
        return rows[-1] if rows else None

    def count(self, run: str | None = None) -> int:
        if run is None:
            return self.db.execute("SELECT COUNT(*) FROM answers").fetchone()[0]
        return self.db.execute("SELECT COUNT(*) FROM answers WHERE run = ?", (run,)).fetchone()[0]

    def runs(self) -> list[str]:
        return [r[0] for r in self.db.execute("SELECT DISTINCT run FROM answers ORDER BY run")]

    def users(self) -> list[str]:
        """The users who answered, in the order of their first answer."""
        return [r[0] for r in self.db.execute("SELECT user FROM answers GROUP BY user ORDER BY MIN(id)")]

    # -- verifying the chain --------------------------------------------------------------------
    def verify(self, seal: bool = True) -> Verified:
        """Walk the chain from the log's genesis: every row's images must match their digest,
        its answer its mu, its settings the settings table, its ``prev`` the hash of the row
        before and its hash its content; the last hash must be the log's head.  Raises
        :class:`LogError` naming the first row that fails (edited, deleted, moved)."""
        meta = self._meta()
        for digest, text in self.db.execute("SELECT digest, json FROM settings"):
            if settings_digest(json.loads(text)) != digest:
                raise LogError(f"{self.path}: the settings {digest[:12]} were edited after answers were given "
                               "under them")
        known = {d for (d,) in self.db.execute("SELECT digest FROM settings")} | {UNRECORDED}
        prev, n = genesis(meta.get("log_id", "")), 0
        cols = ("id",) + _STORED + ("prev", "hash")
        for r in self.db.execute(f"SELECT {', '.join(cols)} FROM answers ORDER BY id"):
            row = dict(zip(cols, r))
            where = f"{self.path}: row {row['id']} (run {row['run']!r}, iteration {row['iteration']}, pair {row['k']})"
            if pngs_digest(row["left_png"], row["right_png"]) != row["images"]:
                raise LogError(f"{where}: its images are not the ones it was answered for (edited)")
            if row["answer"] not in {a.value for a in Answer} or Answer(row["answer"]).mu != row["mu"]:
                raise LogError(f"{where}: its answer {row['answer']!r} and mu {row['mu']} disagree (edited)")
            if row["settings"] not in known:
                raise LogError(f"{where}: its settings {row['settings'][:12]} are not in the log (edited)")
            if row["prev"] != prev:
                raise LogError(f"{where}: the chain breaks before it: the row before it was deleted or rewritten, "
                               "or rows were moved")
            if row_hash(prev, row) != row["hash"]:
                raise LogError(f"{where}: edited after it was written (its content no longer matches its hash)")
            prev, n = row["hash"], n + 1
        if meta.get("head") != prev or meta.get("rows") != str(n):
            raise LogError(f"{self.path}: the chain ends after {n} rows but the log's head records "
                           f"{meta.get('rows')}: rows were deleted from its end")
        return Verified(n, prev, self._check_seal(meta, prev, n) if seal else "not checked (not asked)")

    def _check_seal(self, meta: dict, head: str, rows: int) -> str:
        """"checked", or why the seal could not be checked; raises where it does not match."""
        if "seal" not in meta:
            return "not sealed (written without a key)"
        key = log_key(create=False)
        if key is None:
            return f"not checked: no key at {log_key_path()} (set {KEY_ENV} to the key of whoever wrote it)"
        if not hmac.compare_digest(meta["seal"], seal(key, meta.get("log_id", ""), head, rows)):
            raise LogError(f"{self.path}: its head's seal does not match the key at {log_key_path()}: its rows were "
                           f"rewritten and re-chained without the key, or it was written with another key (set "
                           f"{KEY_ENV} to that key's file)")
        return "checked"

    # -- merging (logs written by workers on other machines) --------------------------------
    def merge(self, other: "ComparisonLog | str | Path", runs: Sequence[str] | None = None) -> int:
        """Copy the answers of another comparison log (all of them, or those of ``runs``) into
        this one, in one transaction, keeping their source, time and settings, chained here.
        The other log's chain is verified first (its seal is another machine's key where a Ray
        worker wrote it, so the seal is not asked).  An answer already here (same run, iteration and pair)
        is skipped if it is the same answer to the same images under the same settings; a
        different one raises :class:`LogError` and nothing is copied.  Returns the rows added."""
        src = other if isinstance(other, ComparisonLog) else ComparisonLog(other, create=False)
        try:
            src.verify(seal=False)  # a worker's log on another machine is sealed with that machine's key
            sql, args = f"SELECT {', '.join(_STORED)} FROM answers", []
            if runs is not None:
                runs = list(runs)
                if not runs:
                    return 0
                sql += f" WHERE run IN ({','.join('?' * len(runs))})"
                args = runs
            rows = [dict(zip(_STORED, r)) for r in src.db.execute(sql + " ORDER BY id", args).fetchall()]
            used = sorted({r["settings"] for r in rows} - {UNRECORDED})
            settings = [(d, src.db.execute("SELECT json FROM settings WHERE digest = ?", (d,)).fetchone()[0])
                        for d in used]
        finally:
            if src is not other:
                src.close()
        added = 0
        with self.transaction():
            self.db.executemany("INSERT OR IGNORE INTO settings VALUES (?, ?)", settings)
            for row in rows:
                have = self.db.execute(f"SELECT {', '.join(_SAME)} FROM answers WHERE run=? AND iteration=? AND k=?",
                                       (row["run"], row["iteration"], row["k"])).fetchone()
                if have is None:
                    self._append(row)
                    added += 1
                elif tuple(have) != tuple(row[c] for c in _SAME):
                    raise LogError(f"cannot merge: run {row['run']!r}, iteration {row['iteration']}, pair {row['k']} "
                                   f"holds a different answer, images or settings in {self.path}")
        return added

    def close(self):
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def migrate_v1(path: str | Path) -> tuple[int, Path]:
    """Upgrade a schema-version-1 log in place to this version: each answer gets the digest of
    the images its PNGs hold and is chained in the order it was written; the settings it was
    given under were not recorded (``UNRECORDED``: a session reuses such an answer when its
    images match, which was version 1's rule).  The original is first copied, owner-only, to
    ``LOG.v1``; the log becomes owner-only too.  Returns (answers migrated, the copy's path)."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"no comparison log at {path}")
    backup = path.with_name(path.name + ".v1")
    with open(path, "rb") as fh:
        if fh.read(16) != b"SQLite format 3\x00":
            raise LogError(f"{path} is not a comparison log of schema version 1; nothing to migrate")
    with closing(sqlite3.connect(path, timeout=30, isolation_level=None)) as db:
        try:
            meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError:
            meta = {}
        if meta.get("application") != APPLICATION or meta.get("schema_version") != "1":
            raise LogError(f"{path} is not a comparison log of schema version 1; nothing to migrate")
        if backup.exists():
            raise LogError(f"{backup} exists: move it away first (it would be the copy of the original)")
        os.close(os.open(backup, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        with closing(sqlite3.connect(backup)) as copy:
            db.backup(copy)
        log_id = uuid.uuid4().hex
        prev, n = genesis(log_id), 0
        db.execute("BEGIN IMMEDIATE")
        try:
            db.execute("DROP INDEX IF EXISTS answers_by_user")
            db.execute("ALTER TABLE answers RENAME TO answers_v1")
            _create(db, _ANSWERS)
            old = ("id", "run", "user", "numeral", "iteration", "k", "left_png", "right_png", "left_traj", "right_traj",
                   "answer", "mu", "source", "answered_at", "extra")
            cols = ("id",) + _STORED + ("prev", "hash")
            for r in db.execute(f"SELECT {', '.join(old)} FROM answers_v1 ORDER BY id").fetchall():
                row = dict(zip(old, r), settings=UNRECORDED)
                row["images"] = pngs_digest(row["left_png"], row["right_png"])
                if row["images"] is None:
                    raise LogError(f"{path}: row {row['id']} holds an image that is not a 28x28 PNG: not migrated")
                digest = row_hash(prev, row)
                db.execute(f"INSERT INTO answers ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                           [row[c] for c in cols[:-2]] + [prev, digest])
                prev, n = digest, n + 1
            db.execute("DROP TABLE answers_v1")
            db.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)", [
                ("schema_version", str(SCHEMA_VERSION)), ("log_id", log_id), ("head", prev), ("rows", str(n))])
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        db.execute("VACUUM")  # give back the pages of the version-1 table
    os.chmod(path, 0o600)  # version 1 left logs readable by everyone; they hold participants' names
    return n, backup


def _matches(log: ComparisonLog, row: LoggedAnswer, query: Query) -> str | None:
    """Why a logged answer may not answer ``query`` (None: it may): other images, or other settings."""
    if row.images != images_digest(query.left, query.right):
        return "images"
    if not log._usable(row.settings):
        return f"settings ({settings_diff(log.settings, log.settings_of(row.settings))})"
    return None


class LoggedSource:
    """Any feedback source, with every answer committed to the log before it is used, and
    queries already in the log answered from it (resume without asking again).

    A logged answer is reused only for the images it was given for and under this process's
    settings (their digests): a query whose run, iteration and pair are in the log with other
    images or settings raises :class:`LogError`.  An interactive source (``answer_round``) gets
    the whole round with the logged answers as ``given``; each answer it yields is committed at
    once and each undo (``Retracted``) takes that answer's row back."""

    def __init__(self, source: FeedbackSource, log: ComparisonLog):
        self.source, self.log = source, log
        self.name, self.kind = source.name, source.kind
        self.asked = 0  # answers the wrapped source gave in this session (re-answers after an undo too)

    def _logged(self, q: Query) -> LoggedAnswer | None:
        row = self.log.lookup(q.run, q.iteration, q.index)
        why = None if row is None else _matches(self.log, row, q)
        if why == "images":
            raise LogError(f"{self.log.path} holds another pair for run {q.run!r}, iteration {q.iteration}, "
                           f"pair {q.index}: the settings, the seed or the code changed since it was answered. "
                           "Use the same settings to resume, or another log (another --out) for a new session")
        if why is not None:
            raise LogError(f"{self.log.path} answered run {q.run!r}, iteration {q.iteration}, pair {q.index} under "
                           f"other {why}; use the same settings to resume, or another log for a new session")
        return row

    def _record(self, q: Query, a: Answer) -> int:
        return self.log.record(q, a, self.kind, q.extra.get("left_traj"), q.extra.get("right_traj"))

    def answer_batch(self, queries: Sequence[Query]) -> list[Answer]:
        queries = list(queries)
        rows = [self._logged(q) for q in queries]
        if all(r is not None for r in rows):
            return [r.answer for r in rows]
        if isinstance(self.source, InteractiveSource):
            return self._interactive_round(queries, [(r.id, r.answer) if r is not None else None for r in rows])
        missing = [q for q, r in zip(queries, rows) if r is None]
        fresh = iter(answer_all(self.source, missing))
        out = [r.answer if r is not None else None for r in rows]
        # the round's answers are committed together before the learner sees any of them
        with self.log.transaction():
            for i, q in enumerate(queries):
                if out[i] is None:
                    out[i] = next(fresh)
                    self._record(q, out[i])
        self.asked += len(missing)
        return out  # type: ignore[return-value]

    def _interactive_round(self, queries: list[Query], rows: list) -> list[Answer]:
        """Each event of the source's round applied to the log the moment it arrives."""
        events = self.source.answer_round(queries, [r[1] if r is not None else None for r in rows])
        with closing(events):  # a failed commit still ends the round (a terminal leaves its key mode)
            for event in events:
                j = event.index
                if isinstance(event, Given):
                    rows[j] = (self._record(queries[j], event.answer), Answer.parse(event.answer))
                    self.asked += 1
                else:  # Retracted: the person took the answer back
                    self.log.retract(rows[j][0])
                    rows[j] = None
        if any(r is None for r in rows):
            raise LogError(f"{self.name}'s round ended with unanswered pairs")
        return [r[1] for r in rows]

    def answer(self, query: Query) -> Answer:
        return self.answer_batch([query])[0]


class ReplaySource:
    """Answers from a log alone.  ``strict`` (the default) first verifies the log's whole chain
    (:meth:`ComparisonLog.verify`: an edited, deleted or moved answer is named before anything
    trains), then checks that the images and settings asked about are the logged ones, so a
    replay that drifted from the logged session fails loudly instead of silently pairing old
    answers with new images."""

    kind = "replay"

    def __init__(self, log: ComparisonLog, name: str = "replay", strict: bool = True):
        self.log, self.name, self.strict = log, name, strict
        if strict:
            log.verify()

    def answer(self, query: Query) -> Answer:
        row = self.log.lookup(query.run, query.iteration, query.index)
        if row is None:
            raise LogError(f"the log has no answer for run {query.run!r}, iteration {query.iteration}, "
                           f"pair {query.index}")
        why = _matches(self.log, row, query) if self.strict else None
        if why is not None:
            raise LogError(f"replay diverged: run {query.run!r}, iteration {query.iteration}, pair {query.index} "
                           f"was answered under other {why} than this replay's (different seed, settings or code?)")
        return row.answer


def main(argv=None) -> int:
    ap = Parser(prog="python -m hitl.log", description="Check or upgrade a comparison log.")
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("verify", help="walk the hash chain; name the first edited, deleted or moved answer"
                   ).add_argument("log")
    sub.add_parser("migrate", help="upgrade a schema-version-1 log (kept beside it as LOG.v1)").add_argument("log")
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        if args.command == "verify":
            with ComparisonLog(args.log, create=False) as log:
                v = log.verify()
            print(f"{args.log}: {v.rows} answers, the chain is intact (head {v.head}); seal {v.seal}")
        else:
            n, backup = migrate_v1(args.log)
            print(f"{args.log}: migrated {n} answers to schema version {SCHEMA_VERSION}: each is now bound to its "
                  "images (their digest) and chained. Version 1 did not record the settings they were given under: "
                  "a session reuses them when their images match, as version 1 did. The log is now readable by "
                  f"its owner alone; the original is kept at {backup}.", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The comparison log (DESIGN decision 6): every answer, committed the moment it is given.

SQLite from the standard library in WAL mode with ``synchronous=FULL``: one row per answer, a
person's answers each committed as its key is pressed, so nothing a person answered is lost to
a crash, a SIGKILL or Ctrl-C (a synthetic source's round of K answers is committed in one
transaction before the learner uses any of it: it is reproducible, and one fsync per answer
was half the cost of a preference round).  A row holds who
answered, which run, numeral, iteration and pair (k), both images as 8-bit PNG (exactly what
was shown: the learner trains on the same quantised images, so a replay is bit-identical), the
raw trajectories, the answer and its mu, the source (oracle / human / replay) and the time.

Sources built on the log, each wrapping from outside (no source needs to know it is logged):

* :class:`LoggedSource` wraps any feedback source: a query already in the log (same run,
  iteration and k, and the same images) is answered from the log — that is how an interrupted
  session resumes without asking again; a new query is asked and committed before the learner
  sees it.  A synthetic source's round is committed in one transaction; an interactive source
  (``answer_round``, the terminal prompt) has each answer committed the moment it is given and
  each undo applied at once.
* :class:`ReplaySource` answers only from the log and checks that the images it is asked about
  are the logged ones — retraining from a log without asking anyone.
"""
from __future__ import annotations

import json
from contextlib import closing, contextmanager
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from hitl.feedback import Answer, FeedbackSource, Given, InteractiveSource, Query, answer_all, quantize

SCHEMA_VERSION = 1
APPLICATION = "writing-lab comparison log"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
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
    UNIQUE (run, iteration, k)
);
CREATE INDEX IF NOT EXISTS answers_by_user ON answers (user, run);
"""


class LogError(RuntimeError):
    """A log file that is corrupt, foreign, of another schema version, or lacks an answer."""


def image_to_png(image) -> bytes:
    a = np.round(np.clip(np.asarray(image, np.float32).reshape(28, 28), 0, 1) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", a)
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise LogError("PNG encoding failed")
    return buf.tobytes()


def png_to_image(blob: bytes) -> np.ndarray:
    a = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_GRAYSCALE)
    if a is None or a.shape != (28, 28):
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


class ComparisonLog:
    """SQLite comparison log.  ``ComparisonLog(path)`` creates or opens one; a file that is not
    a comparison log of this schema raises :class:`LogError` and is left untouched."""

    def __init__(self, path: str | Path, create: bool = True):
        self.path = Path(path)
        exists = self.path.exists() and self.path.stat().st_size > 0
        if not exists and not create:
            raise LogError(f"no comparison log at {self.path}")
        if exists:
            self._check_header()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            # Several processes may open a new log at once (the study's workers): the first to
            # take the write lock creates the schema, the others wait and then find it there.
            # Switching a new file to WAL can report "locked" without waiting: retry it.
            _retry_locked(lambda: self.db.execute("PRAGMA journal_mode=WAL"))
            self.db.execute("PRAGMA synchronous=FULL")
            _retry_locked(lambda: self.db.execute("BEGIN IMMEDIATE"))
            try:
                if not self.db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:  # a new, empty file
                    for statement in filter(str.strip, _SCHEMA.split(";")):
                        self.db.execute(statement)
                    self.db.execute("INSERT INTO meta VALUES ('application', ?)", (APPLICATION,))
                    self.db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
                self.db.execute("COMMIT")
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
            self._check_meta()
        except sqlite3.DatabaseError as exc:
            raise LogError(f"{self.path}: not a usable comparison log ({exc})") from None

    def _check_header(self):
        with open(self.path, "rb") as fh:
            head = fh.read(16)
        if head != b"SQLite format 3\x00":
            raise LogError(f"{self.path} is not a SQLite database (not a comparison log); refusing to touch it")

    def _check_meta(self):
        try:
            meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
            self.db.execute("SELECT id FROM answers LIMIT 1").fetchall()
        except sqlite3.DatabaseError as exc:
            raise LogError(f"{self.path} is a SQLite database but not a comparison log ({exc})") from None
        if meta.get("application") != APPLICATION:
            raise LogError(f"{self.path} is a SQLite database of another application: {meta.get('application')!r}")
        if meta.get("schema_version") != str(SCHEMA_VERSION):
            raise LogError(f"{self.path} has schema version {meta.get('schema_version')}; "
                           f"this code reads version {SCHEMA_VERSION}")
        bad = self.db.execute("PRAGMA quick_check").fetchone()[0]
        if bad != "ok":
            raise LogError(f"{self.path} is corrupt: {bad}")

    # -- writing --------------------------------------------------------------------------
    def record(self, query: Query, answer: Answer, source: str, left_traj=None, right_traj=None) -> int:
        """Commit one answer (durable when this returns).  Returns the row id."""
        answer = Answer.parse(answer)
        extra = {k: v for k, v in query.extra.items() if isinstance(v, (int, float, str, bool))}
        cur = self.db.execute(
            "INSERT INTO answers (run, user, numeral, iteration, k, left_png, right_png, left_traj, "
            "right_traj, answer, mu, source, answered_at, extra) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (query.run, query.user, int(query.numeral), int(query.iteration), int(query.index),
             image_to_png(query.left), image_to_png(query.right), _traj_blob(left_traj), _traj_blob(right_traj),
             answer.value, answer.mu, source, time.time(), json.dumps(extra)))
        return int(cur.lastrowid)

    @contextmanager
    def transaction(self):
        """Several records committed together (one fsync): for synthetic sources, whose answers
        are reproducible; a person's answers are committed one by one."""
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def delete(self, row_id: int) -> None:
        self.db.execute("DELETE FROM answers WHERE id = ?", (int(row_id),))

    # -- reading --------------------------------------------------------------------------
    _COLS = ("id, run, user, numeral, iteration, k, left_png, right_png, answer, mu, source, "
             "answered_at, left_traj, right_traj, extra")

    def _row(self, r) -> LoggedAnswer:
        return LoggedAnswer(r[0], r[1], r[2], r[3], r[4], r[5], png_to_image(r[6]), png_to_image(r[7]),
                            Answer(r[8]), r[9], r[10], r[11], _traj_array(r[12]), _traj_array(r[13]),
                            json.loads(r[14] or "{}"))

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

    # -- merging (logs written by workers on other machines) --------------------------------
    _ROW = ("run, user, numeral, iteration, k, left_png, right_png, left_traj, right_traj, answer, mu, source, "
            "answered_at, extra")
    _SAME = 11  # the first 11 columns say what was asked and answered; source, time, extra may differ

    def merge(self, other: "ComparisonLog | str | Path", runs: Sequence[str] | None = None) -> int:
        """Copy the answers of another comparison log (all of them, or those of ``runs``) into
        this one, in one transaction, keeping their source and time.  An answer already here
        (same run, iteration and pair) is skipped if it is the same answer to the same images;
        a different one raises :class:`LogError` and nothing is copied.  Returns the number of
        rows added."""
        src = other if isinstance(other, ComparisonLog) else ComparisonLog(other, create=False)
        try:
            sql, args = f"SELECT {self._ROW} FROM answers", []
            if runs is not None:
                runs = list(runs)
                if not runs:
                    return 0
                sql += f" WHERE run IN ({','.join('?' * len(runs))})"
                args = runs
            rows = src.db.execute(sql + " ORDER BY id", args).fetchall()
        finally:
            if src is not other:
                src.close()
        added = 0
        self.db.execute("BEGIN IMMEDIATE")
        try:
            for row in rows:
                have = self.db.execute(f"SELECT {self._ROW} FROM answers WHERE run=? AND iteration=? AND k=?",
                                       (row[0], row[3], row[4])).fetchone()
                if have is None:
                    self.db.execute(f"INSERT INTO answers ({self._ROW}) VALUES ({','.join('?' * 14)})", row)
                    added += 1
                elif tuple(have[:self._SAME]) != tuple(row[:self._SAME]):
                    raise LogError(f"cannot merge: run {row[0]!r}, iteration {row[3]}, pair {row[4]} holds a "
                                   f"different answer or images in {self.path}")
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        return added

    def close(self):
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def shows_the_query(row: LoggedAnswer, query: Query) -> bool:
    """Whether a logged answer was given for exactly the images the query shows."""
    return bool(np.array_equal(row.left, quantize(query.left)) and np.array_equal(row.right, quantize(query.right)))


class LoggedSource:
    """Any feedback source, with every answer committed to the log before it is used, and
    queries already in the log answered from it (resume without asking again).

    A logged answer is reused only for the images it was given for: a query whose run,
    iteration and pair are in the log with other images raises :class:`LogError` (the settings
    or the seed changed since).  An interactive source (``answer_round``) gets the whole round
    with the logged answers as ``given``; each answer it yields is committed at once and each
    undo (``Retracted``) deletes that answer's row."""

    def __init__(self, source: FeedbackSource, log: ComparisonLog):
        self.source, self.log = source, log
        self.name, self.kind = source.name, source.kind
        self.asked = 0  # answers the wrapped source gave in this session (re-answers after an undo too)

    def _logged(self, q: Query) -> LoggedAnswer | None:
        row = self.log.lookup(q.run, q.iteration, q.index)
        if row is not None and not shows_the_query(row, q):
            raise LogError(f"{self.log.path} holds another pair for run {q.run!r}, iteration {q.iteration}, "
                           f"pair {q.index}: the settings, the seed or the code changed since it was answered. "
                           "Use the same settings to resume, or another log (another --out) for a new session")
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
                    self.log.delete(rows[j][0])
                    rows[j] = None
        if any(r is None for r in rows):
            raise LogError(f"{self.name}'s round ended with unanswered pairs")
        return [r[1] for r in rows]

    def answer(self, query: Query) -> Answer:
        return self.answer_batch([query])[0]


class ReplaySource:
    """Answers from a log alone.  ``strict`` checks that the images asked about are the logged
    ones, so a replay that drifted from the logged session fails loudly instead of silently
    pairing old answers with new images."""

    kind = "replay"

    def __init__(self, log: ComparisonLog, name: str = "replay", strict: bool = True):
        self.log, self.name, self.strict = log, name, strict

    def answer(self, query: Query) -> Answer:
        row = self.log.lookup(query.run, query.iteration, query.index)
        if row is None:
            raise LogError(f"the log has no answer for run {query.run!r}, iteration {query.iteration}, "
                           f"pair {query.index}")
        if self.strict and not shows_the_query(row, query):
            raise LogError(f"replay diverged: the images of run {query.run!r}, iteration {query.iteration}, "
                           f"pair {query.index} differ from the logged ones (different seed or code?)")
        return row.answer

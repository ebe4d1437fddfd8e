"""The comparison log's integrity (DESIGN decision 6, issue 18): every answer bound to the digest
of its two images and of the settings it was given under, rows chained so that `verify` names
the first edited, deleted or moved one, reuse only when the digests match, a log of another
study refused, foreign files untouched, owner-only files, version-1 logs refused with the
command that migrates them, a full disk told in one line."""
import json
import shutil
import sqlite3
import stat

import numpy as np
import pytest

from hitl.digests import UNRECORDED, images_digest, settings_digest
from hitl.feedback import Answer, Query
from hitl.log import ComparisonLog, LogError, LoggedSource, ReplaySource, main

SETTINGS = {"hitl": {"T": 12, "seed": 0}, "run": "a"}


def _query(run, it, k, seed=0):
    rng = np.random.default_rng([seed, it, k, len(run)])
    return Query(rng.random((1, 28, 28), np.float32), rng.random((1, 28, 28), np.float32), "Ada", 3, it, run, k)


class Fixed:
    """A scripted source: Left for even pairs, Right for odd ones."""

    name, kind = "Ada", "oracle"

    def __init__(self):
        self.calls = 0

    def answer(self, q):
        self.calls += 1
        return Answer.LEFT if q.index % 2 == 0 else Answer.RIGHT


def _filled(path, settings=SETTINGS):
    """A log of 8 answers: runs a and b, iterations 4 and 6, pairs 0 and 1."""
    with ComparisonLog(path, settings=settings) as log:
        src = LoggedSource(Fixed(), log)
        for it in (4, 6):
            for run in ("a", "b"):
                src.answer_batch([_query(run, it, k) for k in range(2)])
    return path


def _sql(path, *statements):
    con = sqlite3.connect(path)
    for s in statements:
        con.execute(s)
    con.commit()
    con.close()


def test_each_answer_carries_the_digests_of_its_images_and_settings(tmp_path):
    path = _filled(tmp_path / "log.sqlite")
    with ComparisonLog(path, settings=SETTINGS) as log:
        rows = log.answers()
        assert len(rows) == 8
        for r in rows:
            q = _query(r.run, r.iteration, r.k)
            assert r.images == images_digest(q.left, q.right)
            assert r.settings == settings_digest(SETTINGS) == log.settings_digest
        assert log.settings_of(rows[0].settings) == json.loads(json.dumps(SETTINGS))
        assert log.verify().rows == 8


def test_an_answer_is_reused_only_for_its_images_and_settings(tmp_path):
    path = _filled(tmp_path / "log.sqlite")
    with ComparisonLog(path, settings=SETTINGS) as log:  # same settings, same images: answered from the log
        source = Fixed()
        assert LoggedSource(source, log).answer_batch([_query("a", 4, k) for k in range(2)]) == [Answer.LEFT,
                                                                                                  Answer.RIGHT]
        assert source.calls == 0
        with pytest.raises(LogError, match="holds another pair"):  # other images
            LoggedSource(Fixed(), log).answer(_query("a", 4, 0, seed=9))
    other = dict(SETTINGS, hitl={"T": 800, "seed": 0})
    with ComparisonLog(path, settings=other) as log:  # the same images under other settings
        with pytest.raises(LogError, match=r"under other settings \(hitl.T: 800 here, 12 in the log\)"):
            LoggedSource(Fixed(), log).answer(_query("a", 4, 0))
        with pytest.raises(LogError, match="run a given under other settings") as err:
            log.check_runs(["b", "a"])  # refused before any work
        assert "\n" not in str(err.value)
        log.check_runs(["c"])  # a run the log does not hold is fine
        assert log.count() == 8


def test_a_log_of_another_study_is_refused_in_one_line(tmp_path):
    path = tmp_path / "log.sqlite"
    with ComparisonLog(path, settings=SETTINGS) as log:
        log.claim_for_study()
        log.claim_for_study()  # the same study again: fine
    _filled(path)
    with ComparisonLog(path, settings=dict(SETTINGS, run="z")) as log:
        with pytest.raises(LogError, match="is the log of another study .run: 'z' here, 'a' in the log.") as err:
            log.claim_for_study()
        assert "\n" not in str(err.value)
    # a log without an owner that holds answers of other settings is refused too
    plain = _filled(tmp_path / "plain.sqlite")
    with ComparisonLog(plain, settings={"other": 1}) as log, pytest.raises(LogError, match="another study"):
        log.claim_for_study()


# -- the hash chain ---------------------------------------------------------------------------------
TAMPER = {  # name: (SQL, the row verify must name, what it must say)
    "mu": ("UPDATE answers SET mu = 0.0, answer = 'right' WHERE id = 7", 7, "edited after it was written"),
    "answer and mu disagree": ("UPDATE answers SET mu = 0.5 WHERE id = 3", 3, "disagree"),
    "user": ("UPDATE answers SET user = 'Eve' WHERE id = 2", 2, "edited after it was written"),
    "source": ("UPDATE answers SET source = 'human' WHERE id = 5", 5, "edited after it was written"),
    "time": ("UPDATE answers SET answered_at = answered_at + 1 WHERE id = 8", 8, "edited after it was written"),
    "image": ("UPDATE answers SET left_png = (SELECT right_png FROM answers WHERE id = 1) WHERE id = 4", 4,
              "images are not the ones"),
    "digest": ("UPDATE answers SET images = (SELECT images FROM answers WHERE id = 1) WHERE id = 6", 6,
               "images are not the ones"),
    "deleted": ("DELETE FROM answers WHERE id = 3", 4, "the chain breaks before it"),
    "moved": ("UPDATE answers SET id = -id WHERE id IN (2, 3); UPDATE answers SET id = 3 WHERE id = -2; "
              "UPDATE answers SET id = 2 WHERE id = -3", 2, "the chain breaks before it"),
    "cut off": ("DELETE FROM answers WHERE id = 8", None, "rows were deleted from its end"),
}


@pytest.mark.parametrize("case", list(TAMPER))
def test_verify_names_the_first_edited_deleted_or_moved_row(tmp_path, case, capsys):
    path = _filled(tmp_path / "log.sqlite")
    assert main(["verify", str(path)]) == 0
    assert "8 answers, the chain is intact" in capsys.readouterr().out
    sql, row, says = TAMPER[case]
    _sql(path, *sql.split("; "))
    with ComparisonLog(path, create=False) as log, pytest.raises(LogError) as err:
        log.verify()
    assert says in str(err.value) and (row is None or f"row {row} " in str(err.value)), str(err.value)
    with pytest.raises(SystemExit) as exit_:  # the command: exit 2, one line
        main(["verify", str(path)])
    err_text = capsys.readouterr().err
    assert exit_.value.code == 2 and err_text.count("\n") == 1 and says in err_text
    assert err_text.startswith("python -m hitl.log: error: ") and "Traceback" not in err_text


def test_edited_settings_are_found(tmp_path):
    path = _filled(tmp_path / "log.sqlite")
    _sql(path, """UPDATE settings SET json = replace(json, '"T":12', '"T":13')""")
    with ComparisonLog(path, create=False) as log, pytest.raises(LogError, match="settings .* were edited"):
        log.verify()


def test_replay_verifies_the_whole_log_before_answering(tmp_path):
    path = _filled(tmp_path / "log.sqlite")
    with ComparisonLog(path, settings=SETTINGS) as log:
        assert ReplaySource(log).answer(_query("b", 6, 1)) == Answer.RIGHT
    _sql(path, "UPDATE answers SET answer = 'left', mu = 1.0 WHERE run = 'b' AND iteration = 6 AND k = 1")
    with ComparisonLog(path, settings=SETTINGS) as log:
        with pytest.raises(LogError, match=r"row 8 \(run 'b', iteration 6, pair 1\): edited"):
            ReplaySource(log)
    with ComparisonLog(_filled(tmp_path / "again.sqlite"), settings={"other": 1}) as log:
        with pytest.raises(LogError, match="replay diverged.*other settings"):
            ReplaySource(log).answer(_query("a", 4, 0))


def test_undo_and_merge_keep_the_chain_intact(tmp_path):
    path = _filled(tmp_path / "log.sqlite")
    with ComparisonLog(path, settings=SETTINGS) as log:
        first = log.answers()[2].id
        log.retract(first)  # rows after it (another run's) are chained anew
        log.retract(log.answers()[-1].id)
        assert log.count() == 6 and log.verify().rows == 6
        merged = ComparisonLog(tmp_path / "merged.sqlite")
        assert merged.merge(log, runs=["b"]) == 2 and merged.merge(log) == 4 and merged.merge(log) == 0
        assert merged.verify().rows == 6
        assert {(r.run, r.iteration, r.k, r.settings, r.images) for r in merged.answers()} == {
            (r.run, r.iteration, r.k, r.settings, r.images) for r in log.answers()}
        merged.close()
    _sql(path, "UPDATE answers SET user = 'Eve' WHERE id = 1")
    with ComparisonLog(tmp_path / "into.sqlite") as into, pytest.raises(LogError, match="row 1 "):
        into.merge(path)  # a tampered log is not merged
    with ComparisonLog(tmp_path / "into.sqlite") as into:
        assert into.count() == 0


# -- files -----------------------------------------------------------------------------------------------
def test_a_foreign_database_is_left_untouched_not_even_switched_to_wal(tmp_path):
    other = tmp_path / "songs.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE songs (title TEXT)")
    con.execute("INSERT INTO songs VALUES ('la')")
    con.commit()
    con.close()
    before = other.read_bytes()
    with pytest.raises(LogError, match="not a comparison log"):
        ComparisonLog(other)
    assert other.read_bytes() == before
    con = sqlite3.connect(other)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    con.close()
    with pytest.raises(LogError, match="is a folder"):
        ComparisonLog(tmp_path)


def test_logs_are_created_owner_only(tmp_path):
    path = _filled(tmp_path / "new" / "deeper" / "log.sqlite")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o700
    with ComparisonLog(path) as log:
        log.count()
        wal = path.with_name(path.name + "-wal")
        assert wal.exists() and stat.S_IMODE(wal.stat().st_mode) == 0o600


def test_a_full_disk_is_one_line_and_loses_nothing_saved(tmp_path):
    path = _filled(tmp_path / "log.sqlite")
    with ComparisonLog(path, settings=SETTINGS) as log:
        pages = log.db.execute("PRAGMA page_count").fetchone()[0]
        log.db.execute(f"PRAGMA max_page_count = {pages}")  # SQLite's own "database or disk is full"
        src = LoggedSource(Fixed(), log)
        with pytest.raises(LogError, match="no space left on the disk") as err:
            for it in range(8, 60, 2):
                src.answer_batch([_query("a", it, k) for k in range(40)])
        assert "\n" not in str(err.value)
    with ComparisonLog(path, settings=SETTINGS) as log:  # free space again: all saved answers are there
        kept = log.verify().rows
        assert kept >= 8 and log.count() == kept
        LoggedSource(Fixed(), log).answer(_query("c", 4, 0))
        assert log.verify().rows == kept + 1


# -- version 1 -----------------------------------------------------------------------------------------
V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE answers (id INTEGER PRIMARY KEY AUTOINCREMENT, run TEXT NOT NULL, user TEXT NOT NULL,
    numeral INTEGER NOT NULL, iteration INTEGER NOT NULL, k INTEGER NOT NULL, left_png BLOB NOT NULL,
    right_png BLOB NOT NULL, left_traj BLOB, right_traj BLOB, answer TEXT NOT NULL, mu REAL, source TEXT NOT NULL,
    answered_at REAL NOT NULL, extra TEXT, UNIQUE (run, iteration, k));
CREATE INDEX answers_by_user ON answers (user, run);
INSERT INTO meta VALUES ('application', 'writing-lab comparison log');
INSERT INTO meta VALUES ('schema_version', '1');
"""


def _v1_log(path):
    from hitl.digests import image_to_png

    con = sqlite3.connect(path)
    con.executescript(V1)
    for k in range(3):
        q = _query("a", 4, k)
        a = Answer.LEFT if k % 2 == 0 else Answer.RIGHT
        con.execute("INSERT INTO answers (run, user, numeral, iteration, k, left_png, right_png, answer, mu, source, "
                    "answered_at, extra) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                    ("a", "Ada", 3, 4, k, image_to_png(q.left), image_to_png(q.right), a.value, a.mu, "human",
                     1000.0 + k, "{}"))
    con.commit()
    con.close()
    return path


def test_a_version_1_log_is_refused_with_the_command_that_migrates_it(tmp_path, capsys):
    path = _v1_log(tmp_path / "old.sqlite")
    with pytest.raises(LogError, match=r"schema version 1.*python -m hitl.log migrate .*old.sqlite"):
        ComparisonLog(path)
    assert main(["migrate", str(path)]) == 0
    assert "migrated 3 answers" in capsys.readouterr().err
    backup = tmp_path / "old.sqlite.v1"
    assert stat.S_IMODE(backup.stat().st_mode) == 0o600 and stat.S_IMODE(path.stat().st_mode) == 0o600
    with pytest.raises(LogError, match="schema version 1"):
        ComparisonLog(backup)  # the original, as it was
    with ComparisonLog(path, settings=SETTINGS) as log:
        rows = log.answers()
        assert [(r.k, r.answer, r.source, r.answered_at, r.settings) for r in rows] == [
            (0, Answer.LEFT, "human", 1000.0, UNRECORDED), (1, Answer.RIGHT, "human", 1001.0, UNRECORDED),
            (2, Answer.LEFT, "human", 1002.0, UNRECORDED)]
        assert log.verify().rows == 3
        source = Fixed()  # a migrated answer is reused when its images match (version 1's rule)
        assert LoggedSource(source, log).answer_batch([_query("a", 4, k) for k in range(3)]) == [
            Answer.LEFT, Answer.RIGHT, Answer.LEFT]
        assert source.calls == 0
        with pytest.raises(LogError, match="holds another pair"):
            LoggedSource(source, log).answer(_query("a", 4, 0, seed=5))
    with pytest.raises(SystemExit) as exit_:  # migrating twice: one line, nothing touched
        main(["migrate", str(path)])
    assert exit_.value.code == 2 and "not a comparison log of schema version 1" in capsys.readouterr().err


# -- python -m hitl.ask --replay -------------------------------------------------------------------------
def test_ask_replay_always_retrains_and_verifies_whatever_its_folder_holds(tmp_path, capsys):
    """A replay folder that already holds a checkpoint (here the live run's own, which a loading
    replay would take as finished) is retrained from the log, and a tampered log is refused."""
    import torch

    from hitl.ask import main as ask, session_settings
    from hitl.config import HitlConfig
    from hitl.runs import RunSpec
    from hitl.train import Algorithm2
    from tests_support import InkRater

    argv = ["--user", "Ada", "--numeral", "3", "--log", str(tmp_path / "ada.sqlite"), "--out", str(tmp_path / "ada"),
            "--T", "10", "--H", "2", "--S", "2", "--K", "2", "--N", "16", "--h-steps", "2", "--replay"]
    cfg = HitlConfig(T=10, H=2, S=2, K=2, N=16, h_steps=2)
    spec = RunSpec.of("Ada", 3, 0)
    with ComparisonLog(tmp_path / "ada.sqlite", settings=session_settings(cfg, spec)) as log:
        live = Algorithm2([spec], {"Ada": InkRater("Ada")}, cfg, log=log, out_dir=tmp_path / "ada").train()
    (tmp_path / "ada-replay").mkdir()
    shutil.copy(tmp_path / "ada" / "checkpoint.pt", tmp_path / "ada-replay" / "checkpoint.pt")
    _sql(tmp_path / "ada.sqlite", "UPDATE answers SET answer = 'both', mu = 0.5 WHERE id = "
                                  "(SELECT max(id) FROM answers)")  # the last round's last answer
    with pytest.raises(SystemExit) as exc:
        ask(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "row 6 (run 'Ada/3/s0', iteration 8, pair 1): edited" in err
    assert err.count("\n") == 1 and "retrained" not in capsys.readouterr().out
    shutil.rmtree(tmp_path / "ada")  # the session again, untampered
    for p in tmp_path.glob("ada.sqlite*"):
        p.unlink()
    with ComparisonLog(tmp_path / "ada.sqlite", settings=session_settings(cfg, spec)) as log:
        live = Algorithm2([spec], {"Ada": InkRater("Ada")}, cfg, log=log, out_dir=tmp_path / "ada").train()
    stale = Algorithm2([RunSpec.of("Ada", 3, 0)], {"Ada": InkRater("Ada")}, cfg)
    stale.iteration = cfg.T  # a "finished" checkpoint of untrained networks, of the same settings
    stale.save_checkpoint(tmp_path / "ada-replay" / "checkpoint.pt")
    assert ask(argv) == 0 and "retrained from the log" in capsys.readouterr().out
    again = torch.load(tmp_path / "ada-replay" / "checkpoint.pt", weights_only=True)
    for part in ("G", "D"):
        for k, v in getattr(live, part).state_dict().items():
            assert torch.equal(v, again[part][k]), (part, k)


def test_a_resumed_study_verifies_its_log_before_any_work(tmp_path, capsys):
    """A study folder whose log had its last answer flipped, or a row deleted, is refused on
    resume in one line naming the row, before any work: no file of the folder changes."""
    from studies.ten_users.cli import main as study

    argv = ["--users", "Ada", "--numerals", "1", "--seeds", "0", "--samples", "16", "--efficiency-users", "0",
            "--permutations", "10", "--progress", "false", "--workers", "1", "--groups", "1", "--hitl-T", "12",
            "--hitl-H", "5", "--hitl-S", "2", "--hitl-K", "4", "--hitl-N", "16", "--out"]
    study([*argv, str(tmp_path / "s")])
    capsys.readouterr()
    flip = ("UPDATE answers SET answer = CASE answer WHEN 'left' THEN 'right' ELSE 'left' END, "
            "mu = CASE answer WHEN 'left' THEN 0.0 ELSE 1.0 END WHERE id = (SELECT max(id) FROM answers)")
    for name, sql, says in (("flipped", flip, "edited after it was written"),
                            ("deleted", "DELETE FROM answers WHERE id = 3", "row 4 ")):
        edited = tmp_path / name
        shutil.copytree(tmp_path / "s", edited)
        _sql(edited / "comparisons.sqlite", sql)
        files = {p: p.stat().st_mtime_ns for p in edited.rglob("*")
                 if p.is_file() and "comparisons" not in p.name and p.name != ".lock"}  # the lock names its holder
        with pytest.raises(SystemExit) as exc:
            study([*argv, str(edited)])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and len(err.strip().splitlines()) == 1, err
        assert says in err and "comparisons.sqlite: row " in err, err
        assert {p: p.stat().st_mtime_ns for p in files if p.exists()} == files


def test_an_edit_rehashed_without_the_key_is_caught_by_the_seal(tmp_path, monkeypatch, capsys):
    """Whoever can write the file and recompute SHA-256 can re-chain every row after an edit;
    the head's keyed seal (the user's key, owner-only) still tells.  Without the key the chain
    verifies and verify says the seal was not checked; with another key it is refused."""
    from hitl.digests import CONTENT, genesis, row_hash

    key = tmp_path / "keys" / "mine.key"
    monkeypatch.setenv("WRITING_LAB_LOG_KEY", str(key))
    path = _filled(tmp_path / "log.sqlite")
    assert key.exists() and stat.S_IMODE(key.stat().st_mode) == 0o600
    with ComparisonLog(path, create=False) as log:
        assert log.verify().seal == "checked"
    # the attack: flip an answer, then recompute every hash after it and the head
    con = sqlite3.connect(path)
    con.execute("UPDATE answers SET answer = 'right', mu = 0.0 WHERE id = 1")
    log_id = dict(con.execute("SELECT key, value FROM meta").fetchall())["log_id"]
    prev = genesis(log_id)
    cols = ", ".join(CONTENT)
    for r in con.execute(f"SELECT id, {cols} FROM answers ORDER BY id").fetchall():
        h = row_hash(prev, dict(zip(CONTENT, r[1:])))
        con.execute("UPDATE answers SET prev = ?, hash = ? WHERE id = ?", (prev, h, r[0]))
        prev = h
    con.execute("UPDATE meta SET value = ? WHERE key = 'head'", (prev,))
    con.commit()
    con.close()
    with ComparisonLog(path, create=False) as log, pytest.raises(LogError, match="seal does not match the key"):
        log.verify()
    with pytest.raises(SystemExit) as exc:
        main(["verify", str(path)])
    assert exc.value.code == 2 and "rewritten and re-chained without the key" in capsys.readouterr().err
    monkeypatch.setenv("WRITING_LAB_LOG_KEY", str(tmp_path / "keys" / "nobody.key"))  # no key here
    with ComparisonLog(path, create=False) as log:
        assert log.verify().seal.startswith("not checked: no key at")
    assert main(["verify", str(path)]) == 0 and "seal not checked" in capsys.readouterr().out
    other = tmp_path / "keys" / "other.key"
    other.write_bytes(b"k" * 32)
    monkeypatch.setenv("WRITING_LAB_LOG_KEY", str(other))
    fresh = _filled(tmp_path / "fresh.sqlite")  # sealed with the other key: fine with it, refused with mine
    with ComparisonLog(fresh, create=False) as log:
        assert log.verify().seal == "checked"
    monkeypatch.setenv("WRITING_LAB_LOG_KEY", str(key))
    with ComparisonLog(fresh, create=False) as log, pytest.raises(LogError, match="written with another key"):
        log.verify()

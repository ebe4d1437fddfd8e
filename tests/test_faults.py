"""Faults (issue 18): a study SIGKILLed at random points, over and over, loses no committed answer,
leaves no orphan process and no temp file, and finishes with the findings of an uninterrupted
run; a full disk ends the study with one line, no temp file, and the same command resumes.

A reduced study (1 user, 1 numeral, 2 seeds, T=16: 40 answers) runs as ``python -m
studies.ten_users`` with two worker processes.  It is killed ``FAULT_KILLS`` times, every
restart resuming in the same folder: the first and every other kill the moment the log holds a
random, growing number of answers (mid-session), the others at a random time (start-up,
training, evaluation, the report); then it runs to the end.  ``python -m pytest
tests/test_faults.py -m thorough`` kills ``THOROUGH_CHAINS`` studies ``THOROUGH_KILLS`` times
each, each in a fresh folder (15 minutes on two loaded cores).  Every process a run starts
carries a tag in its environment, so the test finds them all, re-parented or not."""
import json
import os
import resource
import signal
import sqlite3
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # long: real studies killed and resumed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FAULT_KILLS = 2  # kills of one study in the default run: one mid-session, one at a random time
THOROUGH_CHAINS, THOROUGH_KILLS = 8, 4  # -m thorough: studies killed, and kills of each
TINY = ["--users", "Ada", "--numerals", "1", "--seeds", "0,1", "--samples", "32", "--groups", "2", "--workers", "2",
        "--efficiency-users", "0", "--permutations", "20", "--progress", "false", "--hitl-T", "16", "--hitl-H", "4",
        "--hitl-S", "2", "--hitl-K", "4", "--hitl-N", "16", "--hitl-d-batch", "8", "--hitl-h-steps", "2",
        "--hitl-checkpoint-every", "7"]
ANSWERS = 2 * 4 * 5  # two preference runs, K = 4, rounds at i = 6, 8, 10, 12, 14
ROUND = 2 * 4  # the answers of a round, committed together (both preference runs train in one group)
TAG = "WRITING_LAB_FAULT_TAG"
WAIT = 600  # seconds a run may take on a loaded machine (a limit for hangs, not a measurement)


def _start(out, tag, *extra, preexec=None):
    env = dict(os.environ, **{TAG: tag})
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [ROOT, env.get("PYTHONPATH")]))  # this checkout's code
    err = open(out.parent / f"{out.name}-{tag[:8]}.err", "w")
    return subprocess.Popen([sys.executable, "-m", "studies.ten_users", *TINY, "--out", str(out), *extra], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=err, preexec_fn=preexec), err.name


def _tagged(tag) -> list[int]:
    """Live (not zombie) processes carrying ``tag`` in their environment."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as fh:
                if f"{TAG}={tag}".encode() not in fh.read().split(b"\0"):
                    continue
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().rsplit(")", 1)[1].split()[0] != "Z":
                    found.append(int(pid))
        except OSError:
            continue
    return found


def _no_orphans(tag):
    deadline = time.monotonic() + 60
    while _tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _tagged(tag), f"processes outlived their study: {_tagged(tag)}"


def _answers(out) -> dict:
    """The committed answers, read-only: {(run, iteration, k): (answer, mu, images, settings, user, source, time)}."""
    path = out / "comparisons.sqlite"
    if not path.exists():
        return {}
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30)
        try:
            rows = con.execute("SELECT run, iteration, k, answer, mu, images, settings, user, source, answered_at "
                               "FROM answers").fetchall()
        finally:
            con.close()
    except sqlite3.OperationalError:  # not created yet
        return {}
    return {r[:3]: r[3:] for r in rows}


def _outcome(out) -> dict:
    """What a finished study reports: findings (without timings), tables, final writing, answers."""
    findings = json.loads((out / "findings.json").read_text())
    findings.pop("wall_seconds"), findings.pop("cpu_seconds"), findings.pop("cost")  # costs: not findings
    tables = {p.name: p.read_text() for p in sorted(out.glob("*.csv"))}
    writing = {g.name: np.load(g / "result.npz")["images"].tobytes() for g in sorted((out / "work").iterdir())}
    answers = {k: v[:4] for k, v in _answers(out).items()}  # not who-when: source and time are the run's own
    return {"findings": findings, "tables": tables, "writing": writing, "answers": answers}


def _temp_files(out) -> list:
    return [p for p in out.rglob("*") if ".tmp" in p.name or p.name.endswith(".part")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults") / "reference"
    tag = uuid.uuid4().hex
    t0 = time.monotonic()
    proc, err = _start(out, tag)
    assert proc.wait(WAIT) == 0, open(err).read()[-3000:]
    _no_orphans(tag)
    outcome = _outcome(out)
    assert len(outcome["answers"]) == ANSWERS
    return outcome, time.monotonic() - t0


def _kill_chain(expected, seconds, out, kills: int, rng) -> list:
    """Start a study in the fresh folder ``out`` and SIGKILL it ``kills`` times, at answer counts
    that move through the session and at random times in between; then let it finish."""
    done = []
    for t in range(kills):
        tag = uuid.uuid4().hex
        proc, err = _start(out, tag)
        have = len(_answers(out))
        if t % 2 == 0 and have < ANSWERS - ROUND:  # the moment more answers are committed: mid-session
            target = int(rng.integers(have + 1, ANSWERS - ROUND + 1))
            while proc.poll() is None and len(_answers(out)) < target:
                time.sleep(0.02)
        else:  # a random time: start-up, training, answering, evaluating, writing the report
            try:
                proc.wait(rng.uniform(0.5, seconds))
            except subprocess.TimeoutExpired:
                pass
        before = _answers(out)  # committed before the kill
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        done.append(len(before))
        after = _answers(out)
        lost = sorted(k for k in before if after.get(k) != before[k])
        assert not lost, f"kill {t} lost or changed committed answers: {lost}"
        _no_orphans(tag)
    tag = uuid.uuid4().hex
    proc, err = _start(out, tag)
    assert proc.wait(WAIT) == 0, open(err).read()[-3000:]
    _no_orphans(tag)
    assert not _temp_files(out), _temp_files(out)
    got = _outcome(out)
    for part in ("answers", "findings", "tables", "writing"):
        assert got[part] == expected[part], (part, done)
    from hitl.log import ComparisonLog

    with ComparisonLog(out / "comparisons.sqlite", create=False) as log:
        assert log.verify().rows == ANSWERS
    return done


def _killed_again_and_again(reference, tmp_path, chains: int, kills: int, seed: int) -> list:
    expected, seconds = reference
    rng = np.random.default_rng(seed)
    return [n for c in range(chains) for n in _kill_chain(expected, seconds, tmp_path / f"killed{c}", kills, rng)]


def test_sigkill_at_random_points_loses_nothing_and_changes_no_finding(reference, tmp_path):
    counts = _killed_again_and_again(reference, tmp_path, 1, FAULT_KILLS, seed=18)
    assert any(0 < n < ANSWERS for n in counts), counts  # a kill fell while answers were being given


@pytest.mark.thorough
def test_sigkill_thoroughly(reference, tmp_path):
    counts = _killed_again_and_again(reference, tmp_path, THOROUGH_CHAINS, THOROUGH_KILLS, seed=1818)
    assert sum(0 < n < ANSWERS for n in counts) >= THOROUGH_CHAINS, counts


def _small_disk():
    """In the child: files may grow to 800 KB (group1's checkpoint, with H and its answered
    pairs, outgrows it mid-session; every other file stays smaller); a write beyond fails with
    EFBIG, as a full disk fails with ENOSPC."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (800_000, 800_000))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def test_a_full_disk_is_one_line_leaves_no_temp_file_and_the_study_resumes(reference, tmp_path):
    out = tmp_path / "full"
    tag = uuid.uuid4().hex
    proc, err = _start(out, tag, "--workers", "1", preexec=_small_disk)
    assert proc.wait(WAIT) == 2
    message = open(err).read()
    assert message.count("\n") == 1 and "Traceback" not in message, message
    assert "checkpoint.pt: no space left on the disk" in message and "run the same command again" in message
    assert not _temp_files(out), _temp_files(out)
    saved = _answers(out)
    assert 0 < len(saved) < ANSWERS  # rounds committed before the disk was full (H's checkpoint outgrew it)
    proc, err = _start(out, uuid.uuid4().hex, "--workers", "1")
    assert proc.wait(WAIT) == 0, open(err).read()[-3000:]
    assert all(_answers(out)[k] == v for k, v in saved.items())
    assert _outcome(out) == reference[0]
    _no_orphans(tag)


def test_sigterm_ends_a_study_in_one_line_and_the_same_command_resumes(reference, tmp_path):
    """SIGTERM mid-session: exit status 143 and one line saying what is kept and how to go on;
    every committed answer stays, no process outlives the study, and the same command then
    finishes with the reference's findings."""
    expected, _ = reference
    out = tmp_path / "termed"
    tag = uuid.uuid4().hex
    proc, err = _start(out, tag)
    while proc.poll() is None and len(_answers(out)) < ROUND:
        time.sleep(0.02)
    before = _answers(out)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(WAIT) == 128 + signal.SIGTERM
    lines = open(err).read().strip().splitlines()
    assert lines[-1] == ("python -m studies.ten_users: stopped by SIGTERM: everything saved before it is kept; "
                         "run the same command to resume"), lines[-3:]
    assert not any("Traceback" in ln for ln in lines), lines
    _no_orphans(tag)
    assert all(_answers(out).get(k) == v for k, v in before.items())
    proc, err = _start(out, uuid.uuid4().hex)
    assert proc.wait(WAIT) == 0, open(err).read()[-3000:]
    got = _outcome(out)
    for part in ("answers", "findings", "tables", "writing"):
        assert got[part] == expected[part], part

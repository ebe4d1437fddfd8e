"""The terminal feedback source (hitl.terminal) and ``python -m hitl.ask``: the real prompt driven
through a pseudo-terminal.

``python -m hitl.ask`` runs Algorithm 2 with T=12, H=2, S=2, K=2: rounds at iterations 4, 6, 8
and 10, two pairs each, 8 answers in all.  The first session (24-bit colour) answers, tries an
invalid key, undoes, saves a PNG and is SIGKILLed mid-round; the second (no colour) resumes,
undoes into the killed session's round, answers and quits with q; a third (stdin not a
terminal: the line-mode fallback) finishes, and a replay of the log retrains bit for bit."""
import io
import os
import re
import signal
import sys

import cv2
import numpy as np
import pexpect
import pytest
import torch

from hitl.ask import main
from hitl.terminal import SessionQuit, TerminalSource
from hitl.terminal_view import RAMP, colour_mode, pair_image, render_image, render_pair, visible_width
from hitl.feedback import Answer, Query, answer_all
from hitl.log import ComparisonLog, LogError, LoggedSource

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["--T", "12", "--H", "2", "--S", "2", "--K", "2", "--N", "32", "--h-steps", "2"]
PROMPT = r"answer (\d+) of (\d+) (?:·|\|) iteration (\d+), pair (\d+) of (\d+)"


def _args(tmp):
    return ["--user", "Ada", "--numeral", "3", "--log", str(tmp / "ada.sqlite"), "--out", str(tmp / "ada"), *TINY]


def _spawn(tmp, colour: bool):
    env = dict(os.environ)
    env.pop("NO_COLOR", None)
    env.update(TERM="xterm-256color", COLORTERM="truecolor") if colour else env.update(TERM="xterm", NO_COLOR="1")
    return pexpect.spawn(sys.executable, ["-m", "hitl.ask", *_args(tmp)], cwd=ROOT, env=env, encoding="utf-8",
                         timeout=120, dimensions=(24, 80))


def _prompt(child):
    """Wait for the next screen; returns (answer number, iteration, pair) and the screen's text."""
    child.expect(PROMPT)
    head, top = child.match.groups(), child.before + child.after
    child.expect("q quit")
    return (int(head[0]), int(head[2]), int(head[3])), top + child.before


def _rows(tmp):
    with ComparisonLog(tmp / "ada.sqlite") as log:
        return [(r.id, r.iteration, r.k, r.answer.value, r.mu, r.source, r.answered_at) for r in log.answers()]


def _key(child, key, tmp):
    child.send(key)
    pos, screen = _prompt(child)
    return pos, screen, _rows(tmp)


@pytest.fixture(scope="module")
def first_session(tmp_path_factory):
    """A colour session: l, right arrow, b, an invalid x, u, n, l, u at a round's start, s, b;
    then SIGKILL while pair 2 of iteration 8 is on screen."""
    tmp = tmp_path_factory.mktemp("ask")
    child = _spawn(tmp, colour=True)
    try:
        steps = {"start": (*_prompt(child), _rows(tmp))}
        for name, key in [("l", "l"), ("right-arrow", "\x1b[C"), ("b", "b"), ("x", "x"), ("u", "u"), ("n", "n"),
                          ("l2", "l"), ("u-round", "u"), ("s", "s"), ("b2", "b")]:
            steps[name] = _key(child, key, tmp)
        child.kill(signal.SIGKILL)
        child.close(force=True)
    finally:
        if child.isalive():
            child.close(force=True)
    return tmp, steps, _rows(tmp)


def _answers(rows):
    return [(it, k, a, mu) for _, it, k, a, mu, _, _ in rows]


def test_typed_answers_arrive_in_the_log_with_their_mu(first_session):
    _, steps, _ = first_session
    assert steps["start"][0] == (1, 4, 1) and steps["start"][2] == []
    assert steps["l"][0] == (2, 4, 2) and _answers(steps["l"][2]) == [(4, 0, "left", 1.0)]
    assert steps["right-arrow"][0] == (3, 6, 1) and _answers(steps["right-arrow"][2])[-1] == (4, 1, "right", 0.0)
    assert _answers(steps["b"][2])[-1] == (6, 0, "both", 0.5)
    assert _answers(steps["n"][2])[-1] == (6, 0, "neither", None)
    assert all(r[5] == "human" for r in steps["b2"][2])
    assert "saved answer 1: Left one (mu = 1)" in steps["l"][1]


def test_the_colour_screen_shows_the_pair_in_half_blocks(first_session):
    screen = first_session[1]["start"][1]
    assert "Ada · numeral 3" in screen and "Left one" in screen and "Right one" in screen
    assert screen.count("▀") >= 2 * 28 * 14 and "\x1b[38;2;" in screen and "\x1b[48;2;" in screen


def test_an_invalid_key_changes_nothing_and_shows_a_hint(first_session):
    _, steps, _ = first_session
    pos, screen, rows = steps["x"]
    assert "'x' is not a key here; nothing was recorded" in screen
    assert pos == steps["b"][0] == (4, 6, 2) and rows == steps["b"][2]


def test_undo_removes_exactly_the_last_answer_within_a_round(first_session):
    _, steps, _ = first_session
    pos, screen, rows = steps["u"]
    assert "undone: answer 3 (both) is taken back" in screen
    assert pos == (3, 6, 1)  # the same pair is asked again
    assert rows == steps["b"][2][:-1] == steps["right-arrow"][2]  # the others untouched, ids and times too
    # at the first pair of a round undo explains itself and deletes nothing
    pos, screen, rows = steps["u-round"]
    assert "nothing to undo in this round" in screen and "already trained the preference network H" in screen
    assert pos == steps["l2"][0] == (5, 8, 1) and rows == steps["l2"][2]


def test_s_saves_the_pair_as_a_png(first_session):
    tmp, steps, rows = first_session
    path = re.search(r"saved the pair to (\S+\.png)", steps["s"][1]).group(1)
    assert steps["s"][0] == (5, 8, 1) and steps["s"][2] == steps["l2"][2]
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    png = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    with ComparisonLog(tmp / "ada.sqlite") as log:
        row = log.lookup("Ada/3/s0", 8, 0)  # the pair on screen when s was pressed
    assert png.shape == (16 + 224 + 28, 2 * 224 + 3 * 16)
    np.testing.assert_array_equal(png, pair_image(row.left, row.right))
    np.testing.assert_array_equal(png[16:240:8, 16:240:8], 255 - np.round(row.left[0] * 255).astype(np.uint8))


@pytest.mark.slow
def test_a_killed_session_resumes_at_the_right_query_with_nothing_lost(first_session, tmp_path, monkeypatch, capsys):
    import shutil

    src, _, killed = first_session
    shutil.copytree(src, tmp_path, dirs_exist_ok=True)
    assert _answers(killed)[-1] == (8, 0, "both", 0.5) and len(killed) == 5
    child = _spawn(tmp_path, colour=False)
    try:
        pos, screen = _prompt(child)
        assert pos == (6, 8, 2)  # the first pair the log does not hold
        assert _rows(tmp_path) == killed  # nothing lost or changed
        assert "\x1b[" not in screen and "▀" not in screen and "Ada | numeral 3" in screen
        assert sum(screen.count(c) for c in RAMP[1:]) > 20  # the ASCII ramp draws the numerals
        # undo reaches the answer the killed session gave in this round
        pos, screen, rows = _key(child, "u", tmp_path)
        assert "undone: answer 5 (both)" in screen and pos == (5, 8, 1) and rows == killed[:-1]
        pos, _, rows = _key(child, "r", tmp_path)
        assert pos == (6, 8, 2) and _answers(rows)[-1] == (8, 0, "right", 0.0)
        pos, _, rows = _key(child, "l", tmp_path)
        assert pos == (7, 10, 1) and len(rows) == 6
        child.send("q")
        child.expect(pexpect.EOF)
        assert "session stopped (you pressed q)" in child.before and "To resume at answer 7 of 8" in child.before
        child.close()
        assert child.exitstatus == 1  # not finished
    finally:
        if child.isalive():
            child.close(force=True)
    quit_rows = _rows(tmp_path)
    assert quit_rows == rows

    # the line-mode fallback (stdin not a terminal) finishes the session
    monkeypatch.setattr(sys, "stdin", io.StringIO("both\nn\n"))
    assert main(_args(tmp_path)) == 0
    out = capsys.readouterr().out
    assert "answer 7 of 8 | iteration 10, pair 1 of 2" in out and "done: all 8 answers" in out
    final = _rows(tmp_path)
    assert final[:6] == quit_rows and _answers(final[6:]) == [(10, 0, "both", 0.5), (10, 1, "neither", None)]
    assert sorted((it, k) for _, it, k, *_ in final) == [(i, k) for i in (4, 6, 8, 10) for k in (0, 1)]

    # replaying the log retrains without asking: G and H bit for bit the live session's
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    assert main(_args(tmp_path) + ["--replay"]) == 0
    live = torch.load(tmp_path / "ada" / "checkpoint.pt", weights_only=True)
    again = torch.load(tmp_path / "ada-replay" / "checkpoint.pt", weights_only=True)
    for part in ("G", "D", "H"):
        assert _same(live[part], again[part]), part
    assert _rows(tmp_path) == final  # the replay recorded nothing


def _same(a, b) -> bool:
    """Nested state dicts (H holds its networks' and optimiser's) equal to the last bit."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    return a == b


# -- fast unit tests ---------------------------------------------------------------------------------
def _gradient():
    return np.tile(np.linspace(0, 1, 28, dtype=np.float32), (28, 1))  # ink grows left to right


@pytest.mark.parametrize("mode", ["truecolor", "256", "none"])
@pytest.mark.parametrize("scale", [1, 2])
def test_rendered_numerals_have_the_promised_size(mode, scale):
    lines = render_image(_gradient(), mode, scale)
    assert len(lines) == 14 * scale and all(visible_width(x) == 28 * scale for x in lines)
    pair = render_pair(_gradient(), np.zeros((1, 28, 28)), mode, scale)
    assert len(pair) == 14 * scale and all(visible_width(x) == 56 * scale + 4 for x in pair)
    if mode == "none":
        assert all(x.isascii() and "\x1b" not in x for x in pair)
    else:
        assert all(x.count("▀") == 56 * scale for x in pair)


def test_grey_levels_fall_monotonely_with_ink():
    line = render_image(_gradient(), "truecolor", 1)[0]
    fg = [int(g) for g in re.findall(r"\x1b\[38;2;(\d+);\d+;\d+m", line)]
    assert fg[0] == 255 and fg[-1] == 0 and len(fg) == 28 and all(a > b for a, b in zip(fg, fg[1:]))
    levels = {16: 0, 231: 255, **{232 + i: 8 + 10 * i for i in range(24)}}
    codes = [levels[int(c)] for c in re.findall(r"\x1b\[38;5;(\d+)m", render_image(_gradient(), "256", 1)[0])]
    assert codes[0] == 255 and codes[-1] == 0 and all(a > b for a, b in zip(codes, codes[1:]))
    chars = render_image(_gradient(), "none", 1)[0]
    idx = [RAMP.index(c) for c in chars]
    assert idx[0] == 0 and idx[-1] == len(RAMP) - 1 and all(a <= b for a, b in zip(idx, idx[1:]))


def test_half_blocks_show_every_pixel_exactly_in_24_bit_colour():
    from hitl.terminal_view import grey_levels

    image = np.random.default_rng(5).random((1, 28, 28), np.float32)
    for scale in (1, 2):
        decoded = []
        for line in render_image(image, "truecolor", scale):  # decode: each cell is (fg above, bg below)
            top, bottom, fg, bg = [], [], None, None
            for m in re.finditer(r"\x1b\[(38|48);2;(\d+);\d+;\d+m|▀", line):
                if m.group(0) == "▀":
                    top.append(fg)
                    bottom.append(bg)
                elif m.group(1) == "38":
                    fg = int(m.group(2))
                else:
                    bg = int(m.group(2))
            decoded += [top, bottom]
        want = np.repeat(np.repeat(grey_levels(image), scale, 0), scale, 1)
        np.testing.assert_array_equal(np.array(decoded), want)


def test_colour_follows_the_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert colour_mode({"TERM": "xterm-256color", "COLORTERM": "truecolor"}, Tty()) == "truecolor"
    assert colour_mode({"TERM": "xterm-256color"}, Tty()) == "256"
    assert colour_mode({"TERM": "dumb"}, Tty()) == "none"
    assert colour_mode({"TERM": "xterm", "NO_COLOR": "1"}, Tty()) == "none"
    assert colour_mode({"TERM": "xterm"}, io.StringIO()) == "none"  # not a terminal


def _query(i, k, seed=0, number=0, total=0):
    rng = np.random.default_rng([seed, i, k])
    return Query(rng.random((1, 28, 28), np.float32), rng.random((1, 28, 28), np.float32), "Ada", 3, i,
                 "Ada/3/s0", k, number=number, total=total)


def test_each_answer_is_committed_once_as_it_is_given(tmp_path):
    log = ComparisonLog(tmp_path / "log.sqlite")
    seen = []

    class Watch(io.StringIO):  # what the log holds each time the source reads the next key
        def readline(self):
            seen.append(log.count())
            return super().readline()

    src = TerminalSource("Ada", colour="none", stdin=Watch("l\nright\nb\n"),
                         stdout=io.StringIO())
    logged = LoggedSource(src, log)
    assert logged.answer_batch([_query(4, k) for k in range(3)]) == [Answer.LEFT, Answer.RIGHT, Answer.BOTH]
    assert seen == [0, 1, 2] and log.count() == 3 and logged.asked == 3  # committed at once, not twice
    # a later session is answered from the log without asking
    src.stdin = io.StringIO("")
    assert logged.answer_batch([_query(4, k) for k in range(3)]) == [Answer.LEFT, Answer.RIGHT, Answer.BOTH]
    # other settings (other images for a logged pair) are refused, the answers stay
    with pytest.raises(LogError, match="settings, the seed or the code changed"):
        logged.answer_batch([_query(4, 0, seed=1)])
    # end of input quits with a message saying how to resume; what was answered stays
    with pytest.raises(SessionQuit, match="To resume at answer 4 of 4"):
        logged.answer_batch([_query(6, 0, number=4, total=4)])
    assert log.count() == 3


def test_bad_arguments_give_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="name"):
        TerminalSource(" ")
    with pytest.raises(ValueError, match="colour"):
        TerminalSource("Ada", colour="sepia")
    with pytest.raises(SystemExit) as exc:
        main(["--user", "Ada", "--numeral", "12", "--log", str(tmp_path / "l.sqlite")])
    assert exc.value.code == 2 and "0-9" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--user", "Ada", "--numeral", "3", "--log", str(tmp_path / "none.sqlite"), "--replay"])
    assert exc.value.code == 2 and "no comparison log" in capsys.readouterr().err
    assert not (tmp_path / "none.sqlite").exists()


def test_the_screen_fits_an_80_by_24_terminal_even_with_help(monkeypatch):
    from hitl.terminal import HELP

    monkeypatch.setenv("COLUMNS", "80")
    monkeypatch.setenv("LINES", "24")
    for colour in ("truecolor", "none"):
        src = TerminalSource("Ada", colour=colour, stdin=io.StringIO(), stdout=io.StringIO())
        text = src.screen(_query(510, 9, number=1, total=290), 10, HELP).replace("\x1b[H\x1b[2J", "").lstrip("\n")
        lines = text.splitlines()[:-1]  # without line mode's input prompt (a terminal reads keys)
        lines = lines[1:] if colour == "none" else lines  # without the rule between plain screens
        assert len(lines) <= 24 and max(visible_width(x) for x in lines) <= 80, colour
        assert "answer 1 of 290" in lines[0] and "iteration 510, pair 10 of 10" in lines[0]


def test_unnumbered_pairs_count_this_sessions_answers_and_undo():
    out = io.StringIO()
    src = TerminalSource("Ada", colour="none", stdin=io.StringIO("l\nu\nr\nb\n"), stdout=out)
    assert answer_all(src, [_query(4, k) for k in range(2)]) == [Answer.RIGHT, Answer.BOTH]
    shown = re.findall(r"answer (\d+) \|", out.getvalue())
    assert shown == ["1", "2", "1", "2"]  # answer, undo back to the first pair, answer both
    assert "undone: answer 1 (left) is taken back" in out.getvalue()


def test_a_failed_commit_ends_the_round_and_loses_nothing_committed(tmp_path):
    log = ComparisonLog(tmp_path / "log.sqlite")
    src = TerminalSource("Ada", colour="none", stdin=io.StringIO("l\nr\n"), stdout=io.StringIO())
    logged = LoggedSource(src, log)
    calls = []
    record = log.record

    def flaky(*args, **kwargs):  # the second commit fails (e.g. the disk is full)
        calls.append(1)
        if len(calls) == 2:
            raise OSError("disk full")
        return record(*args, **kwargs)

    log.record = flaky
    with pytest.raises(OSError, match="disk full"):
        logged.answer_batch([_query(4, k) for k in range(2)])
    log.record = record
    assert log.count() == 1 and log.answers()[0].answer == Answer.LEFT


def test_a_session_resumed_on_an_edited_log_is_refused_before_any_pair(first_session, tmp_path, capsys):
    """The answers a person gave are trained on only while their chain verifies: a session whose
    log had an answer flipped ends in one line naming the row, before the learner trains."""
    import shutil
    import sqlite3

    from hitl.ask import main

    tmp = first_session[0]
    shutil.copy(tmp / "ada.sqlite", tmp_path / "ada.sqlite")
    con = sqlite3.connect(tmp_path / "ada.sqlite")
    con.execute("UPDATE answers SET answer = CASE answer WHEN 'left' THEN 'right' ELSE 'left' END, "
                "mu = CASE answer WHEN 'left' THEN 0.0 ELSE 1.0 END WHERE id = (SELECT min(id) FROM answers)")
    con.commit()
    con.close()
    with pytest.raises(SystemExit) as exc:
        main(_args(tmp_path))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "ada.sqlite: row " in err and "edited after it was written" in err, err
    assert not (tmp_path / "ada" / "checkpoint.pt").exists()

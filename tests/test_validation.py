"""Bad input is refused before any work, in one line (issue 18): every option and config field
(unknown tables, wrong types, NaN), the panel's fields and names, the persons at the terminal,
the sample counts against the data, the Ray address; an output folder that is a file; a
checkpoint that is not one.  Both commands take one error path: exit status 2, one line naming
the file, field or option and what is allowed, no traceback unless --debug; nothing already
recorded is lost."""
import json
import socket
import threading

import pytest

from hitl.ask import main as ask
from studies.ten_users.cli import main as study, study_identity, log_settings
from studies.ten_users.config import StudyConfig, hitl_config

TINY = ["--users", "Ada", "--numerals", "1", "--seeds", "0", "--samples", "32", "--groups", "1",
        "--efficiency-users", "0", "--permutations", "10", "--progress", "false",
        "--hitl-T", "6", "--hitl-H", "2", "--hitl-S", "2", "--hitl-K", "2", "--hitl-N", "16", "--hitl-d-batch", "8"]


def refused(command, argv, capsys, prog) -> str:
    """Run a command that must refuse: exit 2 and exactly one line on stderr; returns the line."""
    with pytest.raises(SystemExit) as exc:
        command(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: "), err
    assert "Traceback" not in err and "\x1b" not in err
    return err


def study_refuses(argv, capsys, tmp_path, says: str, created: bool = False) -> str:
    out = tmp_path / "out"
    line = refused(study, [*TINY, "--out", str(out), *argv], capsys, "python -m studies.ten_users")
    assert says in line, line
    assert out.exists() == created and not (out / "work").exists()  # refused before any work
    return line


def _toml(tmp_path, text):
    path = tmp_path / "study.toml"
    path.write_text(text)
    return str(path)


def test_a_misspelt_table_is_refused(tmp_path, capsys):
    study_refuses(["--config", _toml(tmp_path, '[studdy]\nusers = "Ada"\n')], capsys, tmp_path,
                  "unknown table(s) or field(s) 'studdy' at the top level; allowed: [hitl], [study]")


@pytest.mark.parametrize("text, says", [
    ("[hitl]\nd_steps = true\n", "study.toml [hitl]: field 'd_steps' of HitlConfig expects int, an integer; got True"),
    ("[hitl]\nlr_G = nan\n", "field 'lr_G' of HitlConfig expects float, a finite number; got nan"),
    ("[study]\nseeds = 0\n", "field 'seeds' of StudyConfig expects str, a string; got 0"),
    ("[study]\nefficiency_numerals = -1\n", "efficiency_numerals must be >= 0"),
    ("[hitl]\nreal_label_lo = 1.5\n", "real_label_lo must be <= real_label_hi; got 1.5 > 1.2"),
    ("[hitl]\nfake_label_lo = 0.4\nfake_label_hi = 0.1\n", "fake_label_lo must be <= fake_label_hi"),
    ("[hitl]\nlr_D = 0.0\n", "lr_D must be a positive finite learning rate"),
    ("[study]\nefficiency_rounds = 0\n", "efficiency_rounds >= 1"),
    ("[hitl]\nT = 1e400\n", "expects int, an integer"),
])
def test_config_fields_are_of_their_type_finite_and_in_range(tmp_path, capsys, text, says):
    study_refuses(["--config", _toml(tmp_path, text)], capsys, tmp_path, says)


@pytest.mark.parametrize("argv, says", [
    (["--permutations", "-5"], "permutations must be >= 1"),
    (["--hitl-lr-G", "nan"], "--hitl-lr-G: field 'lr_G' of HitlConfig expects float, a finite number; got 'nan'"),
    (["--hitl-d-steps", "true"], "--hitl-d-steps: field 'd_steps' of HitlConfig expects int"),
    (["--users", "A/B"], "user name 'A/B' is not allowed: a name is 1-32 ASCII letters"),
    (["--users", "Ada, Ada"], "users: a name appears twice"),
    (["--users", "Nobody"], "unknown user(s) Nobody; the panel has: Ada, Ben"),
    (["--human", "Nobody"], "--human Nobody: not a user of this study; its users: Ada"),
    (["--samples", "600"], "--samples 600: the data has 500 images of numeral 1, and FID compares equal counts"),
    (["--samples", "24", "--efficiency-users", "1"], "the query-efficiency experiment shows N=16 images"),
    (["--studdy", "x"], "unrecognized arguments: --studdy x (see --help)"),
    (["--numerals", "1,12"], "numerals must be distinct integers 0-9"),
])
def test_options_are_checked_before_any_work(tmp_path, capsys, argv, says):
    study_refuses(argv, capsys, tmp_path, says)


@pytest.mark.parametrize("users, says", [
    ('[{"name": "Zoe", "description": "z", "axes": {"slant": {"target": 0, "weight": 1e308}}}]',
     "users[0] ('Zoe').axes.slant.weight: must be a finite number in [0, 1000], got 1e+308"),
    ('[{"name": "Zoe", "description": "z", "temperature": 1e-320, "axes": {"slant": {"target": 0}}}]',
     "temperature: must be a finite number in [0.001, 1000]"),
    ('[{"name": "\\u001b[31mRed", "description": "z", "axes": {"slant": {"target": 0}}}]',
     "users[0].name: user name '\\x1b[31mRed' is not allowed"),
    ('[{"name": " Ada", "description": "z", "axes": {"slant": {"target": 0}}}]', "user name ' Ada' is not allowed"),
    ('[{"name": "nopref", "description": "z", "axes": {"slant": {"target": 0}}}]', "'nopref' is reserved"),
])
def test_panel_fields_and_names_are_checked(tmp_path, capsys, users, says):
    panel = tmp_path / "panel.json"
    panel.write_text('{"users": %s}' % users)
    line = study_refuses(["--panel", str(panel), "--users", ""], capsys, tmp_path, says)
    assert "\x1b" not in line


def test_a_deeply_nested_panel_is_one_line(tmp_path, capsys):
    panel = tmp_path / "deep.json"
    panel.write_text("[" * 200000 + "]" * 200000)
    study_refuses(["--panel", str(panel)], capsys, tmp_path, "deep.json: nested too deeply to be a panel")
    from oracles.panel import main as panel_main

    line = refused(panel_main, [str(panel)], capsys, "python -m oracles.panel")
    assert "nested too deeply" in line


def test_an_output_folder_that_is_a_file_is_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    out.write_text("not a folder")
    line = refused(study, [*TINY, "--out", str(out)], capsys, "python -m studies.ten_users")
    assert f"{out}: a file stands where a folder is needed" in line
    assert out.read_text() == "not a folder"


@pytest.fixture
def not_ray():
    """A server on a free local port that answers like a web server, not like Ray's gRPC."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            with conn:
                conn.recv(100)
                conn.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n")

    threading.Thread(target=serve, daemon=True).start()
    yield f"127.0.0.1:{srv.getsockname()[1]}"
    srv.close()


def test_a_ray_address_is_checked_quickly_before_any_work(tmp_path, capsys, not_ray):
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    closed = f"127.0.0.1:{free.getsockname()[1]}"
    free.close()  # nothing listens there now
    for address, says in [("nowhere.invalid:1", "cannot resolve 'nowhere.invalid'"),
                          (closed, "no Ray cluster answers there within 5 s"),
                          ("8.8.8.8:6379", "8.8.8.8 is the public address 8.8.8.8; a Ray cluster runs any code"),
                          (not_ray, "something answers there, but not a Ray cluster (no gRPC)"),
                          ("nowhere", "expected 'local', 'auto', HOST:PORT or ray://HOST:PORT")]:
        study_refuses(["--ray", address], capsys, tmp_path, says)


def test_debug_shows_the_traceback(tmp_path):
    from sim.config import ConfigError

    with pytest.raises(ConfigError, match="permutations"):
        study([*TINY, "--out", str(tmp_path / "out"), "--permutations", "-5", "--debug"])


def test_a_log_of_another_study_is_refused_and_kept(tmp_path, capsys):
    """A study started over an old comparisons.sqlite (another seed; study.json and work/ gone)."""
    from hitl.feedback import Answer, Query
    from hitl.log import ComparisonLog

    import numpy as np

    out = tmp_path / "out"
    old = StudyConfig(users="Ada", numerals="1", seeds="0", samples=32, groups=1, efficiency_users=0,
                      permutations=10, seed=7, out=str(out))
    from hitl.config import HitlConfig

    cfg = hitl_config(old, HitlConfig(T=6, H=2, S=2, K=2, N=16, d_batch=8))
    with ComparisonLog(out / "comparisons.sqlite", settings=log_settings(study_identity(old, cfg), old)) as log:
        log.claim_for_study()
        img = np.full((1, 28, 28), 0.5, np.float32)
        log.record(Query(img, 1 - img, "Ada", 1, 4, "Ada/1/s0", 0), Answer.LEFT, "oracle")
    line = study_refuses([], capsys, tmp_path, "is the log of another study (study.seed: 0 here, 7 in the log)",
                         created=True)
    assert "choose another --out" in line or "use another --out" in line
    with ComparisonLog(out / "comparisons.sqlite", create=False) as log:
        assert log.count() == 1 and log.verify().rows == 1  # nothing recorded is lost
    assert not (out / "study.json").exists()


# -- python -m hitl.ask -------------------------------------------------------------------------------
ASK = ["--numeral", "3", "--T", "6", "--H", "2", "--S", "2", "--K", "2", "--N", "16"]


def ask_refuses(argv, capsys, says):
    line = refused(ask, argv, capsys, "python -m hitl.ask")
    assert says in line, line
    return line


def test_ask_checks_its_options_in_one_line(tmp_path, capsys):
    log = ["--log", str(tmp_path / "ada.sqlite")]
    ask_refuses(["--user", "A/B", *ASK, *log], capsys, "--user: user name 'A/B' is not allowed")
    ask_refuses(["--user", "nopref", *ASK, *log], capsys, "'nopref' names the runs without a preference network")
    ask_refuses(["--user", "Ada", *ASK, *log, "--numeral", "12"], capsys, "--numeral must be 0-9; got 12")
    ask_refuses(["--user", "Ada", *ASK, *log, "--lr-G", "nan"], capsys, "--lr-G: field 'lr_G' of HitlConfig expects")
    ask_refuses(["--user", "Ada", *ASK, *log, "--scale", "0"], capsys, "--color/--scale: scale must be")
    bad = tmp_path / "ask.toml"
    bad.write_text("[hitll]\nT = 4\n")
    ask_refuses(["--user", "Ada", *ASK, *log, "--config", str(bad)], capsys, "unknown table(s) or field(s) 'hitll'")
    ask_refuses(["--user", "Ada", *ASK, "--log", str(tmp_path)], capsys, "is a folder, not a comparison log")
    assert not (tmp_path / "ada.sqlite").exists()


def test_a_refused_checkpoint_is_one_line_without_torch_advice(tmp_path, capsys):
    out = tmp_path / "ada"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint at all")
    line = ask_refuses(["--user", "Ada", *ASK, "--log", str(tmp_path / "ada.sqlite"), "--out", str(out)], capsys,
                       "checkpoint.pt is not a checkpoint this code can read")
    assert "weights_only" not in line


def test_the_panel_command_takes_the_same_error_path(tmp_path, capsys):
    from oracles.panel import main as panel_main

    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"users": [{"name": "Zoe", "description": "z", "axes": {"slant": {"target": "up"}}}]}))
    line = refused(panel_main, [str(bad)], capsys, "python -m oracles.panel")
    assert "users[0] ('Zoe').axes.slant.target: expected a number, got 'up'" in line


@pytest.mark.parametrize("argv, says", [
    (["--seed", "-1"], "seed must be an integer in [0, 2**63 - 1]; got -1"),
    (["--seeds", "-1"], "seeds must be an integer in [0, 2**63 - 1]; got -1"),
    (["--seeds", "0,99999999999999999999999"], "seeds must be an integer in [0, 2**63 - 1]"),
    (["--hitl-seed", "-3"], "seed must be an integer in [0, 2**63 - 1]; got -3"),
])
def test_a_seed_out_of_range_is_refused_before_any_work(argv, says, capsys, tmp_path):
    study_refuses(argv, capsys, tmp_path, says)


def test_an_empty_out_is_refused_rather_than_writing_into_the_current_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = refused(study, [*TINY, "--out", ""], capsys, "python -m studies.ten_users")
    assert "out must name the study's folder" in line and list(tmp_path.iterdir()) == []


def test_a_strokes_studys_seeds_are_checked_before_any_work(capsys):
    from studies.strokes.gan import main as gan

    for option in ("--seed", "--data-seed", "--judge-seed"):
        with pytest.raises(SystemExit) as exc:
            gan([option, "-1"])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and "must be an integer in [0, 2**63 - 1]; got -1" in err, err


@pytest.mark.parametrize("damage", ["not a zip", "wrong shape", "no result.json"])
def test_a_damaged_group_result_is_one_line_naming_the_file(damage, capsys, tmp_path):
    """A trained group's files that are not what it wrote (a truncated copy, another study's
    array, a missing record) are refused in one line that names the file and the fix."""
    import numpy as np

    out = tmp_path / "out"
    study([*TINY, "--out", str(out)])
    capsys.readouterr()
    group = next((out / "work").glob("group*"))
    if damage == "not a zip":
        (group / "result.npz").write_bytes(b"PK\x03\x04 truncated")
    elif damage == "wrong shape":
        np.savez_compressed(group / "result.npz", images=np.zeros((5, 3, 28, 28), np.uint8))
    else:
        (group / "result.json").unlink()
        (group / "result.json").write_text("{")
    line = refused(study, [*TINY, "--out", str(out)], capsys, "python -m studies.ten_users")
    assert str(group) in line and "to train the group again" in line, line


@pytest.mark.parametrize("argv, says", [
    (["--hitl-N", "100000000"], "would need about"),
    (["--hitl-T", "99999999999999999999"], "days of CPU"),
])
def test_a_training_beyond_the_machine_is_refused_naming_its_estimate(argv, says, capsys, tmp_path):
    line = study_refuses(argv, capsys, tmp_path, says)
    assert "this machine has" in line or "more than 30 days is refused" in line, line


def test_the_default_study_fits_the_budget():
    from hitl.budget import check_budget
    from hitl.config import HitlConfig

    check_budget(110, HitlConfig(), at_once=2)  # the default: two groups of 110 runs side by side


def test_a_session_beyond_the_machine_is_refused_before_the_terminal(capsys, tmp_path):
    argv = ["--user", "Ada", "--numeral", "3", "--log", str(tmp_path / "a.sqlite"), "--T", "99999999999999999999"]
    line = refused(ask, argv, capsys, "python -m hitl.ask")
    assert "days of CPU" in line and not (tmp_path / "a.sqlite").exists()


def test_scale_and_an_explicit_t_or_h_are_refused_together(capsys, tmp_path):
    line = study_refuses(["--scale", "0.5"], capsys, tmp_path, "--scale 0.5 sets T and H")  # TINY gives both
    assert "--hitl-H and --hitl-T sets them too" in line


def test_the_paper_and_a_contradicting_lever_are_refused_together(capsys):
    from studies.strokes.gan import main as gan

    with pytest.raises(SystemExit) as exc:
        gan(["--paper", "true", "--kl-to-start", "0.5", "--types", "horizontal"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--paper true runs the papers' algorithm, which --kl-to-start 0.5 contradicts" in err


def test_a_bad_checkpoint_is_refused_before_any_group_trains(capsys, tmp_path):
    """Every untrained group's checkpoint is read before the first group trains: a good one
    resumes; a damaged one is refused in one line naming it, while the other group is untouched."""
    out = tmp_path / "out"
    argv = [*TINY, "--seeds", "0,1", "--groups", "2", "--workers", "1", "--out", str(out)]
    study(argv)
    groups = sorted((out / "work").glob("group*"))
    assert len(groups) == 2 and all((g / "checkpoint.pt").exists() for g in groups)
    for g in groups:  # both untrained again, their checkpoints kept: the study resumes from them
        (g / "result.json").unlink()
    study(argv)
    capsys.readouterr()
    for g in groups:
        (g / "result.json").unlink()
    (groups[1] / "checkpoint.pt").write_bytes(b"not a checkpoint")
    line = refused(study, argv, capsys, "python -m studies.ten_users")
    assert f"{groups[1] / 'checkpoint.pt'} is not a checkpoint this code can read" in line, line
    assert not (groups[0] / "result.json").exists()  # group 0 did not train first

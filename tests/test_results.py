"""``results/``: every page is what its checked-in data make, README.md and docs/ quote results only
through generated blocks, and a figure edited by hand anywhere is caught."""
import json
import shutil
from pathlib import Path

import pytest

from sim.errors import UserError
from studies.provenance import Stopwatch
from studies.results import ROOT, check, record, stamp_line, stray_figures, write


def test_every_page_and_block_is_current_and_no_figure_is_typed_by_hand():
    assert check() == []


@pytest.fixture
def tree(tmp_path):
    """A copy of what the results check reads: results/, README.md and docs/."""
    shutil.copytree(ROOT / "results", tmp_path / "results")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    assert check(tmp_path) == []
    return tmp_path


def _edit_first_figure(path: Path, inside: str = "") -> None:
    """Change one digit of the first decimal number (after ``inside``, where given)."""
    import re

    text = path.read_text()
    start = text.index(inside) if inside else 0
    m = re.compile(r"\d\.\d").search(text, start)
    assert m, path
    i = m.start() + 2
    text = text[:i] + str((int(text[i]) + 1) % 10) + text[i + 1:]
    path.write_text(text)


def test_one_number_edited_in_a_results_page_fails_the_check(tree):
    _edit_first_figure(tree / "results" / "ten_users.md", "## Per user")
    assert check(tree) == ["results/ten_users.md: differs from what its data make (run python -m studies.results)"]
    write(tree)
    assert check(tree) == []


def test_one_number_edited_in_the_readme_fails_the_check(tree):
    _edit_first_figure(tree / "README.md", "<!-- generated: ten_users/headline -->")
    assert check(tree) == ["README.md: a generated block differs from results/ (run python -m studies.results)"]


def test_a_figure_typed_into_the_readme_or_a_doc_fails_the_check(tree):
    with open(tree / "docs" / "ten_users.md", "a") as fh:
        fh.write("\nThe ratio is 1.84 on the default panel.\n")
    problems = check(tree)
    assert len(problems) == 1 and problems[0].startswith("docs/ten_users.md: line ") and "1.84" in problems[0]


def test_a_page_no_data_makes_and_a_block_without_data_are_named(tree):
    (tree / "results" / "ablations" / "orphan.md").write_text("# typed by hand\n")
    with open(tree / "README.md", "a") as fh:
        fh.write("\n<!-- generated: nowhere/table -->\n<!-- /generated -->\n")
    problems = check(tree)
    assert "results/ablations/orphan.md: a page no data file makes" in problems
    assert any("generated block 'nowhere/table' has no data" in p for p in problems)


def test_figures_in_code_blocks_and_generated_blocks_are_not_stray():
    text = ("Defaults `--hitl-alpha-max 0.7` and\n```\nratio 1.84\n```\n"
            "<!-- generated: a/b -->\n| 0.72 |\n<!-- /generated -->\nsee [it](results/v1.2.md)\n"
            "\n    python -m x --scale 0.1\n\nbut 3.5 here and 40% there\n")
    assert stray_figures(text) == ["line 12: but 3.5 here and 40% there"]


def test_record_takes_a_finished_studys_findings_with_its_stamp(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(UserError, match="findings.json: no such file"):
        record("strokes_gan", run, root=tmp_path)
    (run / "findings.json").write_text(json.dumps({"summary": []}))
    with pytest.raises(UserError, match="stamp.json: no such file"):
        record("strokes_gan", run, root=tmp_path)
    stamp = Stopwatch().stamp("python -m studies.strokes.gan --seed 3")
    (run / "stamp.json").write_text(json.dumps(stamp))
    out = record("strokes_gan", run, root=tmp_path)
    data = json.loads(out.read_text())
    assert out == tmp_path / "results" / "data" / "strokes_gan.json"
    assert data["findings"] == {"summary": []} and data["stamp"] == stamp
    with pytest.raises(UserError, match="unknown study 'nope'"):
        record("nope", run, root=tmp_path)


def test_a_stamp_names_commit_cpu_date_command_and_cost():
    stamp = {"commit": "abc123", "cpu": "Some CPU", "cores": 2, "date": "2030-01-02", "command": "python -m x",
             "wall_seconds": 125.0, "cpu_seconds": 1234.4}
    line = stamp_line(stamp, "results/data/x.json")
    for part in ("`abc123`", "Some CPU (2 cores)", "2030-01-02", "`python -m x`", "1,234 CPU seconds",
                 "2 min 05 s wall time", "results/data/x.json"):
        assert part in line
    live = Stopwatch().stamp("cmd")
    assert set(live) == set(stamp) and live["cpu_seconds"] >= 0 and live["cores"] >= 1

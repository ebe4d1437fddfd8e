"""The transfer study (``python -m studies.transfer``): a finished study's final generators
re-written by the arm, the findings recomputed on the arm's writing, the gap reported."""
import json

import numpy as np
import pytest

from hitl.config import HitlConfig
from sim.config import ConfigError
from studies.ten_users.cli import run_study
from studies.ten_users.config import StudyConfig
from studies.transfer import TransferConfig, final_trajectories, load_study, main, run_transfer

TINY = dict(users="Ada,Ben", numerals="1", seeds="0,1", samples=24, efficiency_users=0, permutations=20,
            progress=False, workers=1)
CFG = HitlConfig(T=16, H=6, S=2, K=4, N=16, h_steps=2)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("transfer") / "study"
    findings = run_study(StudyConfig(out=str(out), **TINY), CFG)
    return out, findings


def test_the_checkpoints_redraw_the_studys_final_writing(study):
    out, _ = study
    _, _, _, jobs = load_study(out)
    xi, images = final_trajectories(jobs[0])
    assert set(xi) == set(jobs[0].runs)
    for r in jobs[0].runs:
        assert xi[r].shape == (24, 6, 3) and images[r].shape == (24, 1, 28, 28)


@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_transfer_recomputes_the_findings_on_the_arms_writing(study, tmp_path, mode):
    out, findings = study
    r = run_transfer(TransferConfig(run=str(out), mode=mode, workers=1, out=str(tmp_path)))
    # the fast side is the study's own numbers, recomputed from its stored writing
    assert r["fast"]["divergence_ratio"] == pytest.approx(findings["divergence_ratio"])
    assert r["fast"]["win_rate_vs_nopref"] == pytest.approx(findings["win_rate_vs_nopref"])
    arm, gap = r["arm"], r["gap"]
    assert np.isfinite(arm["divergence_ratio"]) and arm["divergence_ratio"] > 0
    assert set(arm["win_rate_vs_nopref"]) == {"Ada", "Ben"}
    assert 0.0 <= arm["readability_mean"] <= 1.0
    assert gap["win_rate_max_abs"] == pytest.approx(max(abs(v) for v in gap["win_rate"].values()))
    assert r["seconds"]["numerals"] == 6 * 24
    saved = json.loads((tmp_path / "transfer.json").read_text())
    assert saved["gap"]["win_rate"] == pytest.approx(gap["win_rate"])
    assert saved["gap"]["divergence_ratio_rel"] == pytest.approx(gap["divergence_ratio_rel"])
    assert "divergence ratio" in (tmp_path / "transfer.md").read_text()
    if mode == "kinematic":  # the kinematic arm writes what the fast writer writes, nearly
        assert gap["win_rate_max_abs"] < 0.1 and abs(gap["divergence_ratio_rel"]) < 0.1


def test_an_unfinished_or_foreign_folder_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(ConfigError, match="no study"):
        run_transfer(TransferConfig(run=str(tmp_path)))
    (tmp_path / "study.json").write_text(json.dumps({"study": dict(TINY, workers=1), "hitl": {}}))
    with pytest.raises(ConfigError, match="not a ten-user study|not finished"):
        run_transfer(TransferConfig(run=str(tmp_path)))
    with pytest.raises(SystemExit) as e:
        main(["--run", str(tmp_path), "--mode", "rigid"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mode" in err[0]

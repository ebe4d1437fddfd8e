"""Scale out through Ray: a reduced ten-user study run as Ray tasks on a local 2-CPU cluster
gives the same numbers as the local run with the same seeds; results and answers come back
to the driver (no shared filesystem assumed); a clear error without Ray; merging logs."""
import json
import sys

import numpy as np
import pytest

from hitl.config import HitlConfig
from hitl.feedback import Answer, Query
from hitl.log import ComparisonLog, LogError
from studies.ten_users.cli import main, run_study
from studies.ten_users.config import StudyConfig
from studies.ten_users.plan import GroupJob

# a local Ray cluster: never two at once on one machine (test workers share this file's group, conftest)
pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.slow]

REDUCED = dict(users="Ada,Ben", numerals="1", seeds="0,1", samples=32, groups=2, efficiency_users=0,
               permutations=100, progress=False)
HITL = HitlConfig(T=12, H=4, S=2, K=4, N=16, d_batch=8, h_steps=2)
KEYS = ("table3", "inter_user_fid", "intra_user_fid", "win_rate_vs_nopref", "win_matrix", "h_accuracy", "answers")


@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    return out, run_study(StudyConfig(out=str(out), workers=1, **REDUCED), HITL)


@pytest.fixture(scope="module")
def cluster():
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def ray_study(local_study, cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("ray")
    return out, run_study(StudyConfig(out=str(out), ray="local", **REDUCED), HITL)


def _rows(path):
    with ComparisonLog(path, create=False) as log:
        return sorted((a.run, a.iteration, a.k, a.user, a.answer.value, a.left.tobytes(), a.right.tobytes(),
                       a.left_traj.tobytes()) for a in log.answers())


def test_study_through_ray_gives_the_local_numbers(local_study, ray_study):
    (lo, f_local), (ro, f_ray) = local_study, ray_study
    assert json.dumps({k: f_local[k] for k in KEYS}, sort_keys=True) == \
        json.dumps({k: f_ray[k] for k in KEYS}, sort_keys=True)
    groups = sorted(p.name for p in (lo / "work").iterdir())
    assert groups == ["group0", "group1"] == sorted(p.name for p in (ro / "work").iterdir())
    for g in groups:
        a, b = np.load(lo / "work" / g / "result.npz"), np.load(ro / "work" / g / "result.npz")
        np.testing.assert_array_equal(a["images"], b["images"])  # the final writing, bit for bit
        assert (ro / "work" / g / "checkpoint.pt").exists()  # the whole group folder came back
        where = json.loads((ro / "work" / g / "ray_task.json").read_text())
        assert where["node"] and where["answers_merged"] > 0 and where["resumed_from"] == []
    # the workers' logs were merged into the driver's: the same answers to the same images
    local_rows, ray_rows = _rows(lo / "comparisons.sqlite"), _rows(ro / "comparisons.sqlite")
    assert len(ray_rows) == sum(f_ray["answers"].values()) == 2 * 2 * HITL.queries_per_run
    assert local_rows == ray_rows
    assert (ro / "report.md").exists() and "Table 3" in (ro / "report.md").read_text()


def test_finished_groups_are_not_run_again(ray_study):
    from studies.scale_out import run_jobs_on_ray

    out, _ = ray_study
    dirs = sorted((out / "work").iterdir())
    stamps = [(d / "result.json").stat().st_mtime_ns for d in dirs]

    def must_not_run(job):  # pragma: no cover - the test fails if it is called
        raise AssertionError(f"{job.dir} was run again")

    jobs = [GroupJob(dir=str(d), specs=(), hitl=HitlConfig(), log=str(out / "comparisons.sqlite")) for d in dirs]
    # an unreachable address proves that nothing connects either
    assert run_jobs_on_ray(must_not_run, jobs, "203.0.113.1:1") == [str(d) for d in dirs]
    assert stamps == [(d / "result.json").stat().st_mtime_ns for d in dirs]


def test_an_unfinished_group_resumes_from_what_the_driver_holds(ray_study):
    """group0 loses its results but keeps its checkpoint and answers on the driver: run again
    through Ray, its task gets both (it trains nothing and asks nothing) and writes the same."""
    out, findings = ray_study
    g0, g1 = out / "work" / "group0", out / "work" / "group1"
    before = json.loads((g0 / "result.json").read_text())
    images = np.load(g0 / "result.npz")["images"]
    stamp1 = (g1 / "result.json").stat().st_mtime_ns
    (g0 / "result.json").unlink()
    (g0 / "result.npz").unlink()
    again = run_study(StudyConfig(out=str(out), ray="local", **REDUCED), HITL)
    after = json.loads((g0 / "result.json").read_text())
    def untimed(result):  # seconds, cpu_seconds, cpu_seconds_by_part, peak memory: costs, not results
        return {k: v for k, v in result.items() if "seconds" not in k and k != "peak_rss_bytes"}
    assert untimed(after) == untimed(before)
    assert after["answers"] and all(n == HITL.queries_per_run for n in after["answers"].values())
    np.testing.assert_array_equal(np.load(g0 / "result.npz")["images"], images)
    where = json.loads((g0 / "ray_task.json").read_text())
    assert where["resumed_from"] == ["checkpoint.pt"]
    assert where["answers_sent"] == sum(after["answers"].values()) and where["answers_merged"] == 0
    assert (g1 / "result.json").stat().st_mtime_ns == stamp1  # the finished group was not run again
    assert json.dumps({k: again[k] for k in KEYS}, sort_keys=True) == json.dumps({k: findings[k] for k in KEYS},
                                                                                  sort_keys=True)


def test_clear_error_without_ray(monkeypatch, tmp_path, capsys):
    from hitl.distributed import RayNotInstalled
    from studies.scale_out import run_jobs_on_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(RayNotInstalled, match=r"pip install -e '\.\[ray\]'"):
        run_jobs_on_ray(lambda job: job.dir, [GroupJob(dir=str(tmp_path / "g"), specs=(), hitl=HitlConfig(),
                                                       log=str(tmp_path / "log.sqlite"))], "local")
    with pytest.raises(SystemExit):
        main(["--users", "Ada", "--numerals", "1", "--seeds", "0", "--samples", "32", "--groups", "1",
              "--efficiency-users", "0", "--progress", "false", "--ray", "local", "--out", str(tmp_path / "s"),
              "--hitl-T", "4", "--hitl-H", "2", "--hitl-N", "16", "--hitl-d-batch", "8", "--hitl-K", "2"])
    assert "pip install -e '.[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "s" / "work").exists()  # nothing was trained


def _query(run, it, k, value):
    img = np.full((1, 28, 28), value, np.float32)
    return Query(left=img, right=1 - img, user="u", numeral=3, iteration=it, run=run, index=k)


def test_merge_copies_rows_once_and_refuses_conflicts(tmp_path):
    a, b = ComparisonLog(tmp_path / "a.sqlite"), ComparisonLog(tmp_path / "b.sqlite")
    a.record(_query("u/3", 5, 0, 0.2), Answer.LEFT, "oracle")
    b.record(_query("u/3", 5, 0, 0.2), Answer.LEFT, "oracle")  # the same answer in both
    b.record(_query("u/3", 5, 1, 0.4), Answer.BOTH, "human")
    b.record(_query("v/3", 5, 0, 0.6), Answer.RIGHT, "oracle")
    assert a.merge(b, runs=["u/3"]) == 1
    assert a.merge(tmp_path / "b.sqlite") == 1  # by path; u/3 rows already there are skipped
    assert a.merge(b) == 0
    got = {(r.run, r.k): (r.answer, r.source, r.mu) for r in a.answers()}
    assert got == {("u/3", 0): (Answer.LEFT, "oracle", 1.0), ("u/3", 1): (Answer.BOTH, "human", 0.5),
                   ("v/3", 0): (Answer.RIGHT, "oracle", 0.0)}
    np.testing.assert_array_equal(a.lookup("v/3", 5, 0).left, b.lookup("v/3", 5, 0).left)
    c = ComparisonLog(tmp_path / "c.sqlite")
    c.record(_query("w/3", 1, 0, 0.1), Answer.LEFT, "oracle")
    c.record(_query("u/3", 5, 1, 0.4), Answer.LEFT, "human")  # contradicts a's answer
    with pytest.raises(LogError, match="different answer"):
        a.merge(c)
    assert a.lookup("w/3", 1, 0) is None and a.count() == 3  # all or nothing
    for log in (a, b, c):
        log.close()


def test_arm_workers_feed_the_study_through_torchrl_ray_collector(cluster, tmp_path):
    """--writer arm --ray local --arm-workers 2: the learner stays here, two Ray arm workers write."""
    cfg = HitlConfig(T=6, H=2, S=2, K=2, N=8, d_batch=4, h_steps=1)
    f = run_study(StudyConfig(out=str(tmp_path / "arm"), users="Ada", numerals="1", seeds="0,1", samples=16,
                              groups=1, writer="arm", ray="local", arm_workers=2, efficiency_users=0,
                              permutations=10, progress=False), cfg)
    assert f["answers"] == {"Ada/1/s0": cfg.queries_per_run, "Ada/1/s1": cfg.queries_per_run}
    assert np.isfinite(f["table3"]["Ada/1"]) and np.isfinite(f["table3"]["nopref/1"])
    assert (tmp_path / "arm" / "report.md").exists()
    with pytest.raises(Exception, match="arm_workers needs --writer arm"):
        StudyConfig(arm_workers=2)

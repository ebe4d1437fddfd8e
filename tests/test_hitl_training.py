"""Algorithms 1 and 2 end to end: learning, determinism, crash-safety, replay."""
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from hitl.config import HitlConfig
from hitl.log import ComparisonLog, LogError, ReplaySource
from hitl.runs import RunSpec
from hitl.train import Algorithm2, train_run
from sim.config import ConfigError
from tests_support import InkRater, checkpointing_config, ink_run_specs

HERE = os.path.dirname(__file__)


def _state_equal(a, b):
    return all(torch.equal(a[k], b[k]) for k in a) and a.keys() == b.keys()


@pytest.mark.slow
def test_preference_network_learns_a_known_utility():
    rater = InkRater()
    cfg = HitlConfig(T=64, H=1, S=2, K=10, N=32, seed=3)
    algo = Algorithm2([RunSpec("ink/5", 5, user="ink", seed=3)], {"ink": rater}, cfg)
    algo.train()
    assert rater.calls >= 300
    images, _ = algo.sample(400, seed=99)  # held-out writing
    scores = algo.preference_scores(images[algo.pref_idx]).numpy()[0]
    u = InkRater.utility(images[0].numpy())
    a, b = np.arange(0, 400, 2), np.arange(1, 400, 2)
    decisive = u[a] != u[b]
    acc = ((scores[a] > scores[b]) == (u[a] > u[b]))[decisive].mean()
    assert acc > 0.8, acc


@pytest.mark.slow
def test_discriminator_alone_teaches_a_recognisable_numeral(mnist):
    from studies.metrics import FeatureExtractor

    algo = train_run(None, 0, HitlConfig(T=300, H=299, seed=1), seed=1, data=mnist)
    images, _ = algo.sample(200, seed=5)
    judge = FeatureExtractor.for_digits(data=mnist).model
    recognised = (judge.predict_proba(images[0].numpy()).argmax(1) == 0).mean()
    assert recognised > 0.5, recognised  # chance is 0.1


@pytest.mark.slow
def test_entropy_reward_makes_the_writing_depend_on_the_noise(mnist):
    """With beta = 0 (the paper) G drifts towards ignoring z; the kNN entropy reward keeps the
    mean trajectories G(z) of different z apart (measured: 1.39-1.68x wider per numeral, 1.51x on average)."""
    def spread(beta):
        specs = [RunSpec(f"nopref/{n}", n, preference=False) for n in (0, 3, 8)]
        algo = Algorithm2(specs, cfg=HitlConfig(T=200, H=199, diversity=beta), data=mnist)
        algo.train()
        _, xi = algo.sample(128, seed=1, mean=True)  # the mean G(z): only what depends on z
        xi = xi.flatten(2)
        return torch.cdist(xi, xi).mean((1, 2)).numpy()

    collapsed, diverse = spread(0.0), spread(0.5)
    assert (diverse > collapsed).all(), (collapsed, diverse)
    assert diverse.mean() > 1.25 * collapsed.mean(), (collapsed, diverse)


def test_same_seed_same_numbers_and_checkpoints_resume(tmp_path):
    cfg = HitlConfig(T=20, H=3, S=2, K=4, N=16, checkpoint_every=5, seed=2)
    specs = [RunSpec("ink/1", 1, user="ink", seed=2), RunSpec("nopref/1", 1, preference=False, seed=2)]
    a = Algorithm2(specs, {"ink": InkRater()}, cfg).train()
    b = Algorithm2(specs, {"ink": InkRater()}, cfg).train()
    assert a.history == b.history and _state_equal(a.G.state_dict(), b.G.state_dict())
    # stop at 10, resume from the checkpoint in a new object, finish: identical to uninterrupted
    _ = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path).train(until=10)
    assert (tmp_path / "checkpoint.pt").exists()
    torch.load(tmp_path / "checkpoint.pt", weights_only=True)  # loads without pickled code
    d = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path)
    assert d.iteration == 10
    d.train()
    assert (_state_equal(a.G.state_dict(), d.G.state_dict())
            and _state_equal(a.pref.net.state_dict(), d.pref.net.state_dict()))
    with pytest.raises(ValueError, match="different configuration"):
        Algorithm2(specs, {"ink": InkRater()}, HitlConfig(T=21, H=3, S=2, K=4, N=16), out_dir=tmp_path)


def test_pair_pool_chooses_among_recent_iterations_and_resumes_mid_window(tmp_path):
    """pair_pool = 3: each round's pairs come from the writing of its iteration and the two
    before it (some shown images were written before the round's own iteration), and a run
    stopped between those iterations resumes to the same numbers (the pool is checkpointed)."""
    cfg = HitlConfig(T=24, H=3, S=4, K=4, N=16, checkpoint_every=5, pair_pool=3, seed=2)
    specs = [RunSpec("ink/1", 1, user="ink", seed=2), RunSpec("nopref/1", 1, preference=False, seed=2)]
    seen, written = [], {}

    def key(image):  # an image as the 8 bits a query shows
        return np.round(np.clip(np.asarray(image, np.float32), 0, 1) * 255).astype(np.uint8).tobytes()

    class Recording(InkRater):
        def answer(self, q):
            seen.append((q.iteration, written[key(q.left)], written[key(q.right)]))
            return super().answer(q)

    class Watched(Algorithm2):  # which iteration wrote each image of the preference run
        def _collect(self, i):
            batch = super()._collect(i)
            for x in batch[("next", "image")][0]:
                written.setdefault(key(x), i)
            return batch

    a = Watched(specs, {"ink": Recording()}, cfg).train()
    assert len(seen) == cfg.K * len(cfg.rounds)
    assert all(r - 2 <= j <= r for r, *w in seen for j in w)  # within the round's window ...
    assert any(j < r for r, *w in seen for j in w)  # ... and not only its own batch
    c = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path).train(until=15)  # round 16 needs 14, 15, 16
    assert sorted(c._pair_pool) == [14]
    d = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path)
    assert d.iteration == 15 and sorted(d._pair_pool) == [14]
    d.train()
    assert a.history == d.history
    assert (_state_equal(a.G.state_dict(), d.G.state_dict())
            and _state_equal(a.pref.net.state_dict(), d.pref.net.state_dict()))
    one = Algorithm2(specs, {"ink": InkRater()}, HitlConfig(**{**cfg.__dict__, "pair_pool": 1})).train()
    assert not _state_equal(one.pref.net.state_dict(), a.pref.net.state_dict())  # the pool changed the pairs
    with pytest.raises(ConfigError, match="pair_pool=5"):
        HitlConfig(S=4, pair_pool=5)


def test_query_sigma_shows_wider_writing_of_the_current_generator_and_leaves_training_streams(tmp_path):
    """query_sigma = s: a round's pairs are written for the query, xi ~ N(G(z), s^2 I) with G as it
    is at the round, none of them an image of the iteration's batch; the pairs spread wider about
    G's mean than the batch's (Sigma = 1); the iterations before the first round are the
    defaults' bit for bit (the queries draw on a stream of their own); and a resumed run repeats."""
    base = dict(T=24, H=3, S=4, K=4, N=16, checkpoint_every=5, seed=2)
    cfg = HitlConfig(**base, query_sigma=3.0)
    specs = [RunSpec("ink/1", 1, user="ink", seed=2), RunSpec("nopref/1", 1, preference=False, seed=2)]
    shown, batches = [], {}

    class Recording(InkRater):
        def answer(self, q):
            shown.append((q.iteration, q.extra["left_traj"], q.extra["right_traj"]))
            return super().answer(q)

    class Watched(Algorithm2):
        def _collect(self, i):
            batch = super()._collect(i)
            batches[i] = (batch["action"][0].clone(), batch["loc"][0].clone())
            return batch

        def _query_writing(self, i):
            images, xi = super()._query_writing(i)
            with torch.no_grad():
                means[i] = self.G(torch.randn(self.R, 4096, self.cfg.z_dim,
                                              generator=torch.Generator().manual_seed(i)))[0].mean(0)
            return images, xi

    means = {}
    a = Watched(specs, {"ink": Recording()}, cfg).train()
    assert len(shown) == cfg.K * len(cfg.rounds)
    for i, left, right in shown:
        acts = batches[i][0].numpy()
        for t in (left, right):  # not an image of the iteration's own batch
            assert np.abs(acts - t).reshape(len(acts), -1).max(-1).min() > 1e-3
    # spread about the mean: the queries' trajectories against the batch's (sigma 3 against Sigma 1)
    q_dev = np.concatenate([np.stack([left, right]) - means[i].numpy() for i, left, right in shown])
    b_dev = np.concatenate([(batches[i][0] - batches[i][1]).numpy() for i in cfg.rounds])
    assert 2.0 < q_dev.std() / b_dev.std() < 4.5
    paper = Algorithm2(specs, {"ink": InkRater()}, HitlConfig(**base)).train(until=cfg.rounds[0] + 1)
    assert a.history[:cfg.rounds[0]] == paper.history[:cfg.rounds[0]]
    assert a.history[cfg.rounds[0]]["d_fake"] == paper.history[cfg.rounds[0]]["d_fake"]  # D steps before the round
    c = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path).train(until=13)
    d = Algorithm2(specs, {"ink": InkRater()}, cfg, out_dir=tmp_path)
    assert c.iteration == 13 and d.iteration == 10  # resumed from the checkpoint of iteration 10
    d.train()
    plain = Algorithm2(specs, {"ink": InkRater()}, cfg).train()
    assert plain.history == d.history and _state_equal(plain.pref.net.state_dict(), d.pref.net.state_dict())
    # recorded settings: an option added later is part of them only where it is on, so a
    # checkpoint or a study recorded before it existed still matches settings that leave it off
    assert "query_sigma" not in HitlConfig().identity() and cfg.identity()["query_sigma"] == 3.0
    with pytest.raises(ConfigError, match="query_sigma"):
        HitlConfig(query_sigma=-1)
    with pytest.raises(ConfigError, match="query_sigma and pair_pool"):
        HitlConfig(query_sigma=2, pair_pool=3)


@pytest.mark.slow
def test_sigkill_mid_session_loses_no_answer_and_resumes(tmp_path):
    log_path, out = tmp_path / "log.sqlite", tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [HERE, os.environ.get("PYTHONPATH")])))
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "workers", "resume_worker.py"), str(log_path),
                             str(out), "0.03"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env)  # tests_support
    deadline = time.time() + 120
    n = 0
    while time.time() < deadline:
        time.sleep(0.2)
        if log_path.exists():
            try:
                n = sqlite3.connect(log_path).execute("SELECT COUNT(*) FROM answers").fetchone()[0]
            except sqlite3.OperationalError:
                n = 0
        if n >= 30 or proc.poll() is not None:
            break
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with ComparisonLog(log_path) as log:
        before = [(r.id, r.run, r.iteration, r.k, r.answer, r.answered_at) for r in log.answers()]
    assert len(before) >= 30
    total = checkpointing_config().queries_per_run
    assert len(before) < total  # killed mid-session

    rater = InkRater()
    log = ComparisonLog(log_path)
    resumed = Algorithm2(ink_run_specs(), {"ink": rater}, checkpointing_config(), log=log, out_dir=out)
    assert 0 < resumed.iteration < checkpointing_config().T
    resumed.train()
    after = [(r.id, r.run, r.iteration, r.k, r.answer, r.answered_at) for r in log.answers()]
    assert after[:len(before)] == before  # nothing committed was lost or changed
    assert len(after) == total and len({(r[1], r[2], r[3]) for r in after}) == total
    assert rater.calls == total - len(before)  # committed queries were not asked again
    # and the result is the one an uninterrupted session gives
    ref = Algorithm2(ink_run_specs(), {"ink": InkRater()}, checkpointing_config(),
                     log=ComparisonLog(tmp_path / "ref.sqlite")).train()
    assert _state_equal(ref.G.state_dict(), resumed.G.state_dict())
    assert _state_equal(ref.pref.net.state_dict(), resumed.pref.net.state_dict())


def test_replaying_a_log_reproduces_the_preference_network_bit_for_bit(tmp_path):
    cfg = HitlConfig(T=24, H=2, S=2, K=5, N=16, seed=4)
    specs = [RunSpec("ink/7", 7, user="ink", seed=4)]
    log = ComparisonLog(tmp_path / "log.sqlite")
    live = Algorithm2(specs, {"ink": InkRater(both_within=0.002)}, cfg, log=log).train()
    assert {r.answer.value for r in log.answers()} >= {"left", "right"}
    replay = ReplaySource(log, name="ink")
    again = Algorithm2(specs, {"ink": replay}, cfg).train()
    assert _state_equal(live.pref.net.state_dict(), again.pref.net.state_dict())
    assert _state_equal(live.G.state_dict(), again.G.state_dict())
    # a replay that drifts (another seed writes other images) fails loudly
    with pytest.raises(LogError, match="diverged"):
        Algorithm2([RunSpec("ink/7", 7, user="ink", seed=5)], {"ink": replay}, cfg).train()


def test_corrupt_or_foreign_logs_give_clear_errors(tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database at all" * 10)
    with pytest.raises(LogError, match="not a SQLite database"):
        ComparisonLog(junk)
    assert junk.read_bytes() == b"this is not a database at all" * 10  # untouched
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE songs (title TEXT)")
    con.commit()
    con.close()
    with pytest.raises(LogError, match="not a comparison log"):
        ComparisonLog(other)
    good = tmp_path / "good.sqlite"
    ComparisonLog(good).close()
    con = sqlite3.connect(good)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    with pytest.raises(LogError, match="schema version 99"):
        ComparisonLog(good)
    with pytest.raises(LogError, match="no comparison log"):
        ComparisonLog(tmp_path / "absent.sqlite", create=False)
    with pytest.raises(LogError, match="no answer"):
        from hitl.feedback import Query

        ReplaySource(ComparisonLog(tmp_path / "empty.sqlite")).answer(
            Query(np.zeros((1, 28, 28)), np.zeros((1, 28, 28)), "x", 1, 3, "r", 0))


def _open_log_and_count(path):
    log = ComparisonLog(path)
    n = log.count("none")
    log.close()
    return n


def test_processes_opening_a_new_log_at_once_all_get_it(tmp_path):
    """The study's worker processes open the same new log together (a race once measured: one
    of two workers saw the file before its schema and called it foreign)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    paths = [tmp_path / f"log{t}.sqlite" for t in range(12)]
    with ProcessPoolExecutor(4, mp_context=get_context("fork")) as pool:
        for path in paths:
            assert list(pool.map(_open_log_and_count, [path] * 8)) == [0] * 8
    # (a foreign database is still refused untouched: test_corrupt_or_foreign_logs_give_clear_errors)


def test_a_reward_model_replaces_h_only_once_alpha_is_positive():
    """``reward_model`` supplies r^HP in eq. 12 for the preference runs; while alpha = 0
    (delayed schedule, i <= H) nothing scores the writing, since eq. 12 gives it no weight."""
    calls = []

    def more_ink(images):
        calls.append(tuple(images.shape))
        return images.flatten(2).sum(-1)

    cfg = HitlConfig(T=8, H=4, S=2, K=4, N=16, seed=5)
    specs = [RunSpec("nopref/3", 3, preference=False), RunSpec("ink/3", 3, user="ink"), RunSpec("ink/8", 8, user="ink")]
    Algorithm2(specs, {"ink": InkRater()}, cfg, reward_model=more_ink).train()
    assert calls == [(2, 16, 1, 28, 28)] * 3  # i = 5, 6, 7: alpha = (i - H) / (T - H) > 0


def test_diversity_fade_hands_the_entropy_weight_to_h():
    """With ``diversity_fade`` a preference run's reward is eq. 12 + beta (1 - alpha) r^ent: it
    differs from the constant-beta reward by exactly -beta alpha z(r^ent); the discriminator-only
    run keeps beta r^ent."""
    cfg = HitlConfig(T=10, H=4, S=2, K=4, N=16, seed=6, diversity=0.5, diversity_fade=False)
    specs = [RunSpec("nopref/3", 3, preference=False), RunSpec("ink/3", 3, user="ink")]
    algo = Algorithm2(specs, {"ink": InkRater()}, cfg)
    algo.train(until=7)
    images = algo.sample(16, seed=1)[0]
    constant, alpha = algo.reward(8, images)
    algo.cfg.diversity_fade = True
    faded, alpha_f = algo.reward(8, images)
    assert alpha == alpha_f == pytest.approx(4 / 6)
    from hitl.losses import knn_entropy_reward, standardize_rewards
    z_ent = standardize_rewards(knn_entropy_reward(images, cfg.diversity_k))
    torch.testing.assert_close(faded[0], constant[0], rtol=0, atol=0)
    torch.testing.assert_close(faded[1] - constant[1], -0.5 * alpha * z_ent[1], rtol=0, atol=1e-6)

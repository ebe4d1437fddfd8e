"""Run names (hitl.runs) and the preference round's named parts (hitl.preference_round)."""
import numpy as np
import pytest
import torch

from hitl.feedback import Answer
from hitl.preference import PreferenceLearner, PreferenceModel
from hitl.preference_round import Asker, PreferenceRound
from hitl.runs import RunSpec, parse_run_name, run_name


def test_run_names_round_trip_and_name_the_discriminator_only_run():
    assert run_name("Ada", 3, 0) == "Ada/3/s0" and run_name("", 7, 1) == "nopref/7/s1"
    for user, numeral, seed in [("Ada", 3, 0), ("", 9, 12), ("Zoë", 0, 5)]:
        assert parse_run_name(run_name(user, numeral, seed)) == (user, numeral, seed)
    spec = RunSpec.of("", 4, 2)
    assert (spec.run, spec.preference, spec.user) == ("nopref/4/s2", False, "")
    assert RunSpec.of("Ben", 4, 2).preference
    with pytest.raises(ValueError, match="'/'"):
        run_name("A/B", 1, 0)
    with pytest.raises(ValueError, match="not a run name"):
        parse_run_name("Ada/3/seed0")


class Recorder:
    """A source that prefers the left image with more ink and records what it was asked."""

    kind = "oracle"

    def __init__(self, name):
        self.name, self.asked = name, []

    def answer_batch(self, queries):
        self.asked.append(list(queries))
        return [Answer.LEFT if q.left.sum() >= q.right.sum() else Answer.RIGHT for q in queries]


@pytest.mark.parametrize("selection", ["random", "active"])
def test_a_round_asks_each_user_once_numbers_the_pairs_and_trains_h(selection):
    model = PreferenceLearner([1, 2, 3], ensemble=2)
    assert isinstance(model, PreferenceModel)
    users = {"ada": Recorder("ada"), "ben": Recorder("ben")}
    askers = [Asker("ada/3/s0", "ada", 3), Asker("ben/3/s0", "ben", 3), Asker("ada/5/s0", "ada", 5)]
    rnd = PreferenceRound(model, users, askers, K=4, selection=selection, h_steps=3, h_batch=8)
    images = torch.rand(3, 16, 1, 28, 28)
    rngs = [np.random.default_rng(p) for p in range(3)]
    out = rnd(20, images, rngs, torch.Generator().manual_seed(0), round_index=2, rounds=5)
    assert out["answers"] == 12 and np.isfinite(out["h_accuracy"])
    assert [len(b) for b in users["ada"].asked] == [8] and [len(b) for b in users["ben"].asked] == [4]
    ada = users["ada"].asked[0]
    assert [q.number for q in ada] == list(range(17, 25)) and {q.total for q in ada} == {40}  # round 2 of 5
    assert [q.run for q in ada] == ["ada/3/s0"] * 4 + ["ada/5/s0"] * 4 and {q.iteration for q in ada} == {20}
    assert [model.count(p) for p in range(3)] == [4, 4, 4]
    shown = {tuple(q.left.ravel()[:5]) for q in ada[:4]} | {tuple(q.right.ravel()[:5]) for q in ada[:4]}
    assert len(shown) == 8  # 2K distinct images of one run


def test_a_round_refuses_a_user_without_a_source():
    with pytest.raises(ValueError, match="no feedback source for user"):
        PreferenceRound(PreferenceLearner([1]), {}, [Asker("ada/3/s0", "ada", 3)], K=2)


def test_stacked_critics_compute_each_run_as_it_would_alone():
    """hitl.networks: run r of a stack has its own weights; its outputs and gradients are those
    of the same network alone (up to float rounding: the chunks' kernels differ)."""
    import torch

    from hitl.networks import ConvCritic

    seeds = list(range(11))  # more than one chunk, the last one short
    stack = ConvCritic(seeds, "D")
    x = torch.rand(11, 7, 1, 28, 28, generator=torch.Generator().manual_seed(1))
    w = torch.randn(11, 7, generator=torch.Generator().manual_seed(2))
    (stack(x) * w).sum().backward()
    for r in (0, 7, 10):
        alone = ConvCritic([seeds[r]], "D")
        out = alone(x[r:r + 1])
        (out * w[r:r + 1]).sum().backward()
        torch.testing.assert_close(out, stack(x)[r:r + 1], rtol=1e-5, atol=1e-6)
        for (name, p), q in zip(alone.named_parameters(), stack.parameters()):
            # every parameter is run-major: run r's block is its r-th of 11
            torch.testing.assert_close(p.grad.reshape(-1), q.grad.reshape(11, -1)[r], rtol=1e-4, atol=1e-6, msg=name)


def test_h_computes_a_pair_drawn_twice_once_with_the_same_gradient():
    """PreferenceLearner.fit: a minibatch drawn with replacement, each distinct pair computed
    once and weighted by its count, has the gradient of the minibatch with its copies."""
    import numpy as np
    import torch
    from tensordict import TensorDict

    from hitl.losses import PreferenceLoss
    from hitl.networks import ConvCritic
    from hitl.preference import PreferenceLearner

    rng = np.random.default_rng(0)
    h = PreferenceLearner([5, 6], ensemble=2)
    for p, n in ((0, 6), (1, 40)):  # few answers: many copies in a minibatch of 32
        for _ in range(n):
            h.add(p, rng.random((1, 28, 28), dtype=np.float32), rng.random((1, 28, 28), dtype=np.float32),
                  float(rng.choice([0.0, 0.5, 1.0])))
    ref = ConvCritic([0, 0, 0, 0], "H")
    ref.load_state_dict(h.net.state_dict())
    grads = {}
    h.opt.step = lambda: grads.update({n: p.grad.clone() for n, p in h.net.named_parameters()})
    h.fit(1, 32, torch.Generator().manual_seed(3))
    # the reference: every draw computed, copies and all, in the order fit draws them
    gen = torch.Generator().manual_seed(3)
    left, right, mu = torch.zeros(4, 32, 1, 28, 28), torch.zeros(4, 32, 1, 28, 28), torch.zeros(4, 32)
    for p in range(2):
        pr = h.pairs[p]
        for e in range(2):
            sel = torch.randint(h.count(p), (32,), generator=gen)
            left[2 * p + e] = torch.as_tensor(np.stack([pr["left"][i] for i in sel]))
            right[2 * p + e] = torch.as_tensor(np.stack([pr["right"][i] for i in sel]))
            mu[2 * p + e] = torch.as_tensor([pr["mu"][i] for i in sel])
    PreferenceLoss(ref)(TensorDict(left=left, right=right, mu=mu))["loss_preference"].backward()
    for n, p in ref.named_parameters():
        torch.testing.assert_close(grads[n], p.grad, rtol=1e-4, atol=1e-7, msg=n)


@pytest.mark.parametrize("kind", ["cnn", "descriptors"])
def test_accuracies_of_every_run_in_one_call_equal_each_runs_accuracy(kind):
    """AnsweredPairs.accuracies scores every run's held-out pairs in one call of the stacked H
    (each in its own slot, padded to the longest) and gives exactly what accuracy gives run by
    run: runs with other numbers of pairs, a run without pairs (nan) and one not scored (None)."""
    from hitl.preference import DescriptorPreferenceLearner

    seeds = [1, 2, 3, 4]
    if kind == "cnn":
        model = PreferenceLearner(seeds, ensemble=3)
    else:
        model = DescriptorPreferenceLearner(seeds, [3, 3, 5, 5], lambda x, n: x.reshape(len(x), -1)[:, ::97], 2)
    gen = np.random.default_rng(0)
    for p in range(4):
        for _ in range(12):
            model.add(p, gen.random((1, 28, 28)), gen.random((1, 28, 28)), float(gen.integers(0, 2)))
    model.fit(5, 8, torch.Generator().manual_seed(0))
    tests = []
    for n in (7, 30, 0):
        tests.append((gen.random((n, 1, 28, 28), np.float32), gen.random((n, 1, 28, 28), np.float32),
                      gen.random(n) < 0.5))
    tests.append(None)
    got = model.accuracies(tests)
    want = [model.accuracy(p, *t) for p, t in enumerate(tests[:2])]
    assert got[:2] == want and 0 < got[0] < 1 and 0 < got[1] < 1
    assert np.isnan(got[2]) and got[3] is None
    with pytest.raises(ValueError, match="one entry per run"):
        model.accuracies(tests[:2])

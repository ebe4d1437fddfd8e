"""The cached judges (sim.classifier.cached_classifier / cached_module) do not depend on the
program that trained them: its thread count, or its random state.

On two threads a parallel reduction sums in another order than on one, and the strokes judge
trained so differed from the one-thread judge by up to 0.1 in a weight (every floor and FID of
the strokes studies moved with it); whichever program filled the cache first decided every
later study's numbers.  And a training that reseeds torch left the run that trained the judge
on another random stream than the runs that load it.

And the judge's fast pooling (sim.classifier.max_pool_2x2) gives max_pool2d's numbers exactly.
"""
import numpy as np
import pytest
import torch

from sim.classifier import GlyphClassifier, cached_classifier, max_pool_2x2
from sim.datasets import mnist_5k


def _judge(tmp_path, folder, monkeypatch, images, labels):
    monkeypatch.setenv("WRITING_LAB_CACHE", str(tmp_path / folder))
    return cached_classifier("probe", images, labels, 10, seed=1, epochs=1)


def test_cached_judge_is_the_same_on_any_thread_count_and_leaves_the_callers_state(tmp_path, monkeypatch):
    data = mnist_5k()
    images, labels = np.array(data.images[:512]), np.array(data.labels[:512])
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)  # 512 digits, one epoch: enough for two threads to sum otherwise
        torch.manual_seed(7)
        on_two = _judge(tmp_path, "two", monkeypatch, images, labels)
        after = torch.rand(3)
        assert torch.get_num_threads() == 2  # the caller's thread count is restored
        torch.manual_seed(7)
        assert torch.equal(after, torch.rand(3))  # ... and its random stream untouched
        torch.set_num_threads(1)
        on_one = _judge(tmp_path, "one", monkeypatch, images, labels)
    finally:
        torch.set_num_threads(threads)
    a, b = on_two.state_dict(), on_one.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # and the judge read back from the cache is the one trained
    again = _judge(tmp_path, "two", monkeypatch, images, labels).state_dict()
    assert all(torch.equal(again[k], a[k]) for k in a)


def _want_the_judge(path, log, out):
    """One process asking the cache for a judge whose training is slow and says when it runs."""
    import time

    from sim.classifier import cached_module

    def train():
        with open(log, "a") as fh:
            fh.write("trained\n")
        time.sleep(1.0)  # long enough that the other process asks while this one trains
        torch.manual_seed(0)
        return torch.nn.Linear(3, 2)

    torch.save(cached_module(path, lambda: torch.nn.Linear(3, 2), train).state_dict(), out)


@pytest.mark.slow
def test_two_processes_that_want_one_judge_at_once_train_it_once(tmp_path):
    """Two studies (or two test workers) starting together: the second waits for the first's
    judge and loads it, instead of training its own copy beside it."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    path, log = tmp_path / "cache" / "probe.pt", tmp_path / "log.txt"
    procs = [ctx.Process(target=_want_the_judge, args=(path, log, tmp_path / f"out{i}.pt")) for i in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert log.read_text() == "trained\n"
    a, b = (torch.load(tmp_path / f"out{i}.pt", weights_only=True) for i in range(2))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not list(path.parent.glob("*.tmp*"))


def test_fast_pooling_is_max_pool2d_exactly_and_training_keeps_its_gradient():
    """Outside autograd, max_pool_2x2 is two strided maxima: the same numbers as F.max_pool2d
    (odd sizes drop their last row and column, ties and NaN as it has them); where a gradient
    is wanted it is F.max_pool2d, whose gradient goes to one element of a tie."""
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(0)
    for shape in [(200, 32, 28, 28), (7, 10, 24, 24), (3, 2, 7, 9), (2, 1, 3, 2)]:
        x = torch.randn(shape, generator=g)
        x[x < -0.5] = 0.0  # ties, as after a relu
        x[0, 0, 0, 0] = float("nan")
        with torch.no_grad():
            fast = max_pool_2x2(x)
        torch.testing.assert_close(fast, F.max_pool2d(x, 2), rtol=0, atol=0, equal_nan=True)
    tie = torch.ones(1, 1, 2, 2, requires_grad=True)
    max_pool_2x2(tie).sum().backward()
    assert tie.grad.sum() == 1 and tie.grad.max() == 1  # one element takes the gradient, as max_pool2d's
    judge = GlyphClassifier(3).eval()
    images = torch.rand(16, 1, 28, 28, generator=g)
    with torch.no_grad():
        got = judge.features(images)
        want = F.relu(judge.fc1(F.max_pool2d(F.relu(judge.conv2(F.max_pool2d(F.relu(judge.conv1(images)), 2))), 2)
                                .flatten(1)))
    assert torch.equal(got, want)

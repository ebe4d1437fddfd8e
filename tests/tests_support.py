"""Shared test helpers: synthetic raters with known utilities, and a small preference run to
train (importable by worker processes that have ``tests/`` on their ``PYTHONPATH``)."""
import time

import numpy as np

from hitl.config import HitlConfig
from hitl.feedback import Answer
from hitl.runs import RunSpec


class InkRater:
    """Prefers more ink (thicker, bigger writing): utility = mean intensity of the image."""

    kind = "oracle"

    def __init__(self, name="ink", delay=0.0, both_within=0.0):
        self.name, self.delay, self.both_within = name, delay, both_within
        self.calls = 0

    @staticmethod
    def utility(images):
        return np.asarray(images, np.float32).reshape(len(images), -1).mean(1)

    def answer(self, q):
        self.calls += 1
        if self.delay:
            time.sleep(self.delay)
        u1, u2 = self.utility(q.left[None])[0], self.utility(q.right[None])[0]
        if abs(u1 - u2) <= self.both_within:
            return Answer.BOTH
        return Answer.LEFT if u1 > u2 else Answer.RIGHT


def ink_run_specs():
    """One preference run: numeral 3 written for the ink rater."""
    return [RunSpec("ink/3", 3, user="ink", seed=7)]


def checkpointing_config():
    """A short Algorithm 2 (T=40, 5 pairs a round every 2 iterations) that checkpoints every 6."""
    return HitlConfig(T=40, H=4, S=2, K=5, N=16, checkpoint_every=6, h_steps=3, seed=11)


def assert_writes_deterministic_and_batch_free(writer, xi, k: int):
    """``writer`` writes ``xi`` the same twice, and its k-th numeral alone as within the batch."""
    a, b = writer.write(xi), writer.write(xi)
    np.testing.assert_array_equal(a.tip_paths, b.tip_paths)
    np.testing.assert_array_equal(a.images, b.images)
    alone = writer.write(xi[k:k + 1])
    np.testing.assert_array_equal(alone.tip_paths[0], a.tip_paths[k])
    np.testing.assert_array_equal(alone.images[0], a.images[k])
    return a


def train_recording_batches(algo):
    """Train ``algo`` (an Algorithm2 fed by arm workers) to its T, recording each iteration's
    batch and a copy of the G that wrote it; closes it.  Returns ``(algo, [(G, batch), ...])``."""
    import copy

    record = []
    collect = algo._collect

    def watched(i):
        g = copy.deepcopy(algo.G)  # the learner's G when iteration i is collected
        batch = collect(i)
        record.append((g, batch.clone()))
        return batch

    algo._collect = watched
    try:
        algo.train()
    finally:
        algo.close()
    return algo, record

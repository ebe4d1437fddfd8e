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

"""The preference network's learner (Algorithm 1, lines 16-17): H for P runs, each with an
ensemble of E members, its optimiser and the pairs answered so far.

Used by Algorithm 2 and by the query-efficiency experiments.  Each ensemble member draws its own
minibatches from its run's answers (a bootstrap), which is what makes their disagreement a
useful signal for active pair selection.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from hitl.losses import PreferenceLoss
from hitl.networks import ConvCritic, stream_seed


class PreferenceLearner:
    def __init__(self, seeds, ensemble: int = 1, lr: float = 1e-3):
        self.P, self.E = len(seeds), int(ensemble)
        self.net = ConvCritic([stream_seed(s, e) for s in seeds for e in range(self.E)], "H")
        self.opt = torch.optim.Adam(self.net.parameters(), lr=lr, betas=(0.5, 0.999))
        self.loss = PreferenceLoss(self.net)
        self.pairs = [{"left": [], "right": [], "mu": []} for _ in range(self.P)]

    def add(self, p: int, left, right, mu: float) -> None:
        """One answered pair of run p (mu = 1, 0 or 0.5; Neither never gets here)."""
        if mu is None or not np.isfinite(mu):
            raise ValueError("a pair answered Neither (mu undefined) is abandoned, not added")
        self.pairs[p]["left"].append(np.asarray(left, np.float32))
        self.pairs[p]["right"].append(np.asarray(right, np.float32))
        self.pairs[p]["mu"].append(float(mu))

    def count(self, p: int) -> int:
        return len(self.pairs[p]["mu"])

    def fit(self, steps: int, batch: int, gen: torch.Generator, only=None) -> float:
        """Adam steps on eq. 2.  ``only``: per run, the pair indices to train on (Algorithm 1 as
        printed: just this round's pairs, all of them in every step); default: minibatches of
        ``batch`` pairs drawn from every answer so far.  Returns the last minibatch accuracy."""
        P, E = self.P, self.E
        data = {}
        for p in range(P):
            idx = range(self.count(p)) if only is None else only[p]
            idx = list(idx)
            if idx:
                pr = self.pairs[p]
                data[p] = (torch.as_tensor(np.stack([pr["left"][i] for i in idx])),
                           torch.as_tensor(np.stack([pr["right"][i] for i in idx])),
                           torch.as_tensor([pr["mu"][i] for i in idx], dtype=torch.float32))
        if not data:
            return float("nan")
        m = batch if only is None else max(len(v[2]) for v in data.values())
        acc = float("nan")
        for _ in range(steps):
            left = torch.zeros(P * E, m, 1, 28, 28)
            right = torch.zeros_like(left)
            mu = torch.full((P * E, m), 0.5)
            w = torch.zeros(P * E, m)
            for p, (lt, rt, mt) in data.items():
                for e in range(E):
                    j = p * E + e
                    sel = torch.randint(len(mt), (m,), generator=gen) if only is None else torch.arange(len(mt))
                    n = len(sel)
                    left[j, :n], right[j, :n], mu[j, :n], w[j, :n] = lt[sel], rt[sel], mt[sel], 1.0
            out = self.loss(TensorDict(left=left, right=right, mu=mu, weight=w))
            self.opt.zero_grad()
            out["loss_preference"].backward()
            self.opt.step()
            acc = float(out["accuracy"])
        return acc

    @torch.no_grad()
    def member_scores(self, images: torch.Tensor) -> torch.Tensor:
        """Rewards ``[P, E, n]`` of images ``[P, n, 1, 28, 28]``."""
        h = self.net(images.repeat_interleave(self.E, 0))
        return h.reshape(self.P, self.E, -1)

    def scores(self, images: torch.Tensor) -> torch.Tensor:
        """r^HP: the ensemble's mean reward ``[P, n]``."""
        return self.member_scores(images).mean(1)

    def accuracy(self, p: int, left, right, prefer_left) -> float:
        """Agreement with decisive judgements on held-out pairs of run p."""
        l = torch.as_tensor(np.asarray(left, np.float32))
        r = torch.as_tensor(np.asarray(right, np.float32))
        imgs = torch.zeros(self.P, 2 * len(l), 1, 28, 28)
        imgs[p] = torch.cat([l, r])
        s = self.scores(imgs)[p].numpy()
        return float(((s[:len(l)] > s[len(l):]) == np.asarray(prefer_left, bool)).mean())

    def state_dict(self) -> dict:
        pairs = {}
        for p, pr in enumerate(self.pairs):
            n = len(pr["mu"])
            pairs[str(p)] = {"left": torch.as_tensor(np.stack(pr["left"])) if n else torch.zeros(0, 1, 28, 28),
                             "right": torch.as_tensor(np.stack(pr["right"])) if n else torch.zeros(0, 1, 28, 28),
                             "mu": torch.as_tensor(pr["mu"], dtype=torch.float32)}
        return {"net": self.net.state_dict(), "opt": self.opt.state_dict(), "pairs": pairs}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        for p, v in state["pairs"].items():
            self.pairs[int(p)] = {"left": list(v["left"].numpy()), "right": list(v["right"].numpy()),
                                  "mu": v["mu"].tolist()}

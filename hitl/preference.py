"""The preference network's learner (Algorithm 1, lines 16-17): H for P runs, each with an
ensemble of E members, and the pairs answered so far.

* :class:`PreferenceLearner` — the paper's CNN H, trained by Adam on eq. 2.  Each ensemble
  member draws its own minibatches from its run's answers (a bootstrap), which is what makes
  their disagreement a useful signal for active pair selection.
* :class:`DescriptorPreferenceLearner` — ours: H linear in injected image descriptors, eq. 2
  solved exactly per round.
* :class:`PreferenceModel` — the typed interface Algorithm 2 and a preference round
  (``hitl.preference_round``) use: any model with it can take H's place
  (``Algorithm2(preference_model=factory)``, a :data:`PreferenceModelFactory`).
* :class:`AnsweredPairs` — what both models share: the answered pairs, ``count``, ``scores``,
  held-out ``accuracy`` and the pairs' part of a checkpoint.
"""
from __future__ import annotations

import hashlib
from typing import Callable, Protocol, Sequence, runtime_checkable

import numpy as np
import torch
from tensordict import TensorDict

from hitl.losses import PreferenceLoss
from hitl.networks import ConvCritic, adam
from hitl.runs import RunSpec
from sim.seeding import stream_seed


@runtime_checkable
class PreferenceModel(Protocol):
    """H for P runs with an ensemble of E members: what Algorithm 2 and a preference round ask of it."""

    P: int  # preference runs
    E: int  # ensemble members per run

    def add(self, p: int, left, right, mu: float) -> None:
        """One answered pair of run p (mu = 1, 0 or 0.5; a Neither never gets here)."""

    def count(self, p: int) -> int:
        """Answered pairs of run p so far."""

    def fit(self, steps: int, batch: int, gen: torch.Generator, only=None) -> float:
        """Train on the answers (Algorithm 1, line 16); ``only``: per run, the pair indices to
        train on (the paper's one step on this round's pairs).  Returns a training accuracy."""

    def member_scores(self, images: torch.Tensor) -> torch.Tensor:
        """Every member's reward ``[P, E, n]`` of images ``[P, n, 1, 28, 28]``."""

    def scores(self, images: torch.Tensor) -> torch.Tensor:
        """r^HP of eq. 12: the ensemble's mean reward ``[P, n]``."""

    def accuracy(self, p: int, left, right, prefer_left) -> float:
        """Agreement of run p's H with decisive judgements on held-out pairs."""

    def accuracies(self, tests) -> list:
        """``accuracy`` of every run in one call: ``tests[p] = (left, right, prefer_left)`` or None."""

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


# builds H for the preference runs of a stack from their seeds and specs
PreferenceModelFactory = Callable[[Sequence[int], Sequence[RunSpec]], PreferenceModel]


class AnsweredPairs:
    """What every preference model of P runs shares (the interface Algorithm 2 uses): the pairs
    answered so far (Algorithm 1's data set D and M), ``count``, ``scores`` (the ensemble mean
    of ``member_scores``), held-out ``accuracy`` and the pairs' part of a checkpoint."""

    P: int
    E: int

    def _init_pairs(self) -> None:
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

    def member_scores(self, images: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def scores(self, images: torch.Tensor) -> torch.Tensor:
        """r^HP: the ensemble's mean reward ``[P, n]``."""
        return self.member_scores(images).mean(1)

    def accuracy(self, p: int, left, right, prefer_left) -> float:
        """Agreement with decisive judgements on held-out pairs of run p (``accuracies`` with
        run p's pairs alone: the others' slots blank)."""
        tests = [None] * self.P
        tests[p] = (left, right, prefer_left)
        return self.accuracies(tests)[p]

    def accuracies(self, tests) -> list[float | None]:
        """``accuracy`` of every run at once: ``tests[p]`` is run p's ``(left, right,
        prefer_left)`` (or None: no pairs).  One call of the stacked model scores every run's
        pairs in its own slot (padded with blank images to the longest), where a call of
        ``accuracy`` per run scores all P slots for one of them."""
        tests = list(tests)
        if len(tests) != self.P:
            raise ValueError(f"accuracies needs one entry per run ({self.P}); got {len(tests)}")
        n = max((len(t[0]) for t in tests if t is not None), default=0)
        s = None
        if n > 0:
            imgs = torch.zeros(self.P, 2 * n, 1, 28, 28)
            for p, t in enumerate(tests):
                if t is not None and len(t[0]):
                    k = len(t[0])
                    imgs[p, :k] = torch.as_tensor(np.asarray(t[0], np.float32))
                    imgs[p, k:2 * k] = torch.as_tensor(np.asarray(t[1], np.float32))
            s = self.scores(imgs).numpy()
        out: list[float | None] = []
        for p, t in enumerate(tests):
            if t is None or not len(t[0]):  # no pairs, no agreement (nan)
                out.append(None if t is None else float("nan"))
                continue
            k = len(t[0])
            out.append(float(((s[p, :k] > s[p, k:2 * k]) == np.asarray(t[2], bool)).mean()))
        return out

    def _pairs_state(self) -> dict:
        pairs = {}
        for p, pr in enumerate(self.pairs):
            n = len(pr["mu"])
            pairs[str(p)] = {"left": torch.as_tensor(np.stack(pr["left"])) if n else torch.zeros(0, 1, 28, 28),
                             "right": torch.as_tensor(np.stack(pr["right"])) if n else torch.zeros(0, 1, 28, 28),
                             "mu": torch.as_tensor(pr["mu"], dtype=torch.float32)}
        return pairs

    def _load_pairs(self, pairs: dict) -> None:
        """Re-add every checkpointed pair (through ``add``, so derived caches are rebuilt)."""
        self._init_pairs()
        for p, v in pairs.items():
            for left, right, mu in zip(v["left"].numpy(), v["right"].numpy(), v["mu"].tolist()):
                self.add(int(p), left, right, mu)


class PreferenceLearner(AnsweredPairs):
    """The paper's H: the CNN of ``hitl.networks.ConvCritic``, E members per run, Adam on eq. 2.

    Two regularisers against fitting the answers' noise (ours, off by default): ``weight_decay``
    (decoupled, AdamW; Loshchilov & Hutter 2019) and ``shift``: each training image moved by up
    to ``shift`` pixels in x and y at every step (translation augmentation: W(.) centres a
    glyph by its centre of mass, so a person's taste does not depend on a pixel's offset)."""

    def __init__(self, seeds, ensemble: int = 1, lr: float = 1e-3, weight_decay: float = 0.0, shift: int = 0):
        self.P, self.E = len(seeds), int(ensemble)
        if weight_decay < 0 or not 0 <= shift <= 4:
            raise ValueError(f"weight_decay must be >= 0 and shift in 0..4 pixels; got {weight_decay}, {shift}")
        self.net = ConvCritic([stream_seed(s, e) for s in seeds for e in range(self.E)], "H")
        self.opt = (adam(self.net.parameters(), lr) if weight_decay == 0 else
                    torch.optim.AdamW(self.net.parameters(), lr=lr, betas=(0.5, 0.999), weight_decay=weight_decay,
                                      fused=True))
        self.shift = int(shift)
        self.loss = PreferenceLoss(self.net)
        self._init_pairs()

    @classmethod
    def of(cls, seeds, cfg, ensemble: int | None = None) -> "PreferenceLearner":
        """H as a ``HitlConfig`` sets it: its ensemble (or ``ensemble``), ``lr_H``, ``h_weight_decay``, ``h_shift``."""
        return cls(seeds, cfg.ensemble if ensemble is None else ensemble, cfg.lr_H, cfg.h_weight_decay, cfg.h_shift)

    def _shifted(self, x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Every image of ``x [R, M, 1, 28, 28]`` translated by its own integer (dy, dx) in
        [-shift, shift], the border filled with background (0)."""
        a = self.shift
        R, M = x.shape[:2]
        d = torch.randint(-a, a + 1, (2, R * M), generator=gen)
        pad = torch.nn.functional.pad(x.reshape(R * M, 28, 28), (a, a, a, a))
        ar = torch.arange(28)
        rows = (ar[None] + a - d[0][:, None])[:, :, None]
        cols = (ar[None] + a - d[1][:, None])[:, None, :]
        return pad[torch.arange(R * M)[:, None, None], rows, cols].reshape(x.shape)

    def _answered(self):
        """Every run's answered pairs in one store, rebuilt only when answers came in since the
        last fit: images ``[2 n, 1, 28, 28]`` (pair k's left at 2k, its right at 2k + 1), ``mu
        [n]`` and each run's first pair in it."""
        counts = tuple(self.count(p) for p in range(self.P))
        if getattr(self, "_store_counts", None) != counts:
            images = [np.stack([a for lr in zip(pr["left"], pr["right"]) for a in lr]) for pr in self.pairs if pr["mu"]]
            self._store = (torch.as_tensor(np.concatenate(images)) if images else torch.zeros(0, 1, 28, 28),
                           torch.as_tensor([m for pr in self.pairs for m in pr["mu"]], dtype=torch.float32),
                           np.concatenate([[0], np.cumsum(counts)[:-1]]))
            self._store_counts = counts
        return self._store

    def fit(self, steps: int, batch: int, gen: torch.Generator, only=None) -> float:
        """Adam steps on eq. 2.  ``only``: per run, the pair indices to train on (Algorithm 1 as
        printed: just this round's pairs, all of them in every step); default: minibatches of
        ``batch`` pairs drawn with replacement from every answer so far (each member its own
        draws, a bootstrap).  A pair drawn c times in a minibatch is computed once with weight
        c: the same loss as c copies, without c - 1 of the forward and backward passes.
        Returns the last minibatch accuracy."""
        P, E = self.P, self.E
        images, mus, first = self._answered()
        chosen = {p: torch.as_tensor(list(range(self.count(p)) if only is None else only[p]), dtype=torch.long)
                  for p in range(P)}
        chosen = {p: c for p, c in chosen.items() if len(c)}
        if not chosen:
            return float("nan")
        acc = float("nan")
        for _ in range(steps):
            rows = []  # (member row, distinct pairs in the store, their multiplicity)
            for p, pool in chosen.items():
                for e in range(E):
                    if only is None:
                        pick, times = torch.randint(len(pool), (batch,), generator=gen).unique(return_counts=True)
                        rows.append((p * E + e, int(first[p]) + pool[pick], times.float()))
                    else:
                        rows.append((p * E + e, int(first[p]) + pool, torch.ones(len(pool))))
            m = max(len(k) for _, k, _ in rows)
            pair = torch.zeros(P * E, m, dtype=torch.long)  # padding: pair 0 with weight 0
            w = torch.zeros(P * E, m)
            for j, k, times in rows:
                pair[j, :len(k)], w[j, :len(k)] = k, times
            both = images[torch.cat([2 * pair, 2 * pair + 1], 1)]  # [P E, 2 m, 1, 28, 28]: lefts, then rights
            if self.shift:
                both = self._shifted(both, gen)
            out = self.loss(TensorDict(left=both[:, :m], right=both[:, m:], mu=mus[pair], weight=w))
            self.opt.zero_grad()
            out["loss_preference"].backward()
            self.opt.step()
            acc = float(out["accuracy"])
        # eq. 2 of the last minibatch per run (mean over its members; NaN: a run without
        # answers yet), for the training curves (hitl.curves)
        per_member = out["loss_preference_per_run"].reshape(P, E).mean(1)
        self.last_loss = torch.where(torch.tensor([p in chosen for p in range(P)]), per_member, float("nan"))
        return acc

    @torch.no_grad()
    def member_scores(self, images: torch.Tensor) -> torch.Tensor:
        """Rewards ``[P, E, n]`` of images ``[P, n, 1, 28, 28]``."""
        h = self.net(images.repeat_interleave(self.E, 0))
        return h.reshape(self.P, self.E, -1)

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "opt": self.opt.state_dict(), "pairs": self._pairs_state()}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self._load_pairs(state["pairs"])


class DescriptorPreferenceLearner(AnsweredPairs):
    """H as a Bradley-Terry model linear in style descriptors (ours, not the paper's CNN):
    ``H(x) = w . phi(x)`` with ``phi = [f, f^2]`` of a descriptor vector ``f(x)``, the linear
    reward over hand-designed features of active preference-based reward learning (Sadigh et
    al. 2017).  Same interface as :class:`PreferenceLearner`, so Algorithm 2, active selection
    and the checkpoints use either.

    ``featurize(images [M, 1, 28, 28], numerals [M]) -> [M, F]`` is injected (``hitl`` sees no
    oracle); ``numerals`` gives each run's numeral.  Each fit solves eq. 2 plus ``l2 |w|^2`` to
    convergence by Newton's method on every answer so far (the ``steps``/``batch`` of the CNN
    do not apply); ensemble member e > 0 fits a bootstrap resample, member 0 all answers."""

    def __init__(self, seeds, numerals, featurize, ensemble: int = 1, l2: float = 1e-3, newton_steps: int = 25):
        if len(numerals) != len(seeds):
            raise ValueError(f"one numeral per run: {len(seeds)} runs but {len(numerals)} numerals")
        self.P, self.E = len(seeds), int(ensemble)
        self.numerals = [int(n) for n in numerals]
        self.featurize, self.l2, self.newton_steps = featurize, float(l2), int(newton_steps)
        self._init_pairs()
        self.w = None  # [P, E, 2F] weights on the standardised phi; None before the first fit
        self.scale = None  # [P, 2F] each run's phi spread over its answered images
        self._last_phi = (None, None)  # (digest of the images, their phi) of the last scoring

    def _phi(self, images: np.ndarray, numerals: np.ndarray) -> np.ndarray:
        f = np.asarray(self.featurize(images, numerals), np.float64)
        return np.concatenate([f, f * f], 1)

    def _init_pairs(self) -> None:
        super()._init_pairs()
        self.phi = [{"left": [], "right": []} for _ in range(self.P)]  # phi of each answered image

    def add(self, p: int, left, right, mu: float) -> None:
        super().add(p, left, right, mu)
        phi = self._phi(np.stack([self.pairs[p]["left"][-1], self.pairs[p]["right"][-1]]),
                        np.full(2, self.numerals[p]))
        self.phi[p]["left"].append(phi[0]), self.phi[p]["right"].append(phi[1])

    def fit(self, steps: int = 0, batch: int = 0, gen: torch.Generator | None = None, only=None) -> float:
        """Newton's method on eq. 2 + L2 for every run and member; returns the accuracy of
        member 0 on the decisive answers it was fitted to (mean over runs)."""
        if only is not None:
            raise ValueError("the descriptor H refits on every answer (h_replay=True); got only=")
        gen = gen or torch.Generator().manual_seed(0)
        n_max = max(self.count(p) for p in range(self.P))
        if n_max == 0:
            return float("nan")
        F2 = next(len(ph["left"][0]) for ph in self.phi if ph["left"])
        d = torch.zeros(self.P, n_max, F2, dtype=torch.float64)  # phi(left) - phi(right), standardised
        mu = torch.full((self.P, n_max), 0.5, dtype=torch.float64)
        valid = torch.zeros(self.P, n_max, dtype=torch.float64)
        scale = torch.ones(self.P, F2, dtype=torch.float64)
        for p, (pr, ph) in enumerate(zip(self.pairs, self.phi)):
            n = len(pr["mu"])
            if n:
                pl, prr = torch.as_tensor(np.stack(ph["left"])), torch.as_tensor(np.stack(ph["right"]))
                scale[p] = torch.cat([pl, prr]).std(0, unbiased=False).clamp_min(1e-3)
                d[p, :n] = (pl - prr) / scale[p]
                mu[p, :n] = torch.as_tensor(pr["mu"], dtype=torch.float64)
                valid[p, :n] = 1.0
        # bootstrap counts per member (member 0: every answer once)
        counts = valid[:, None].repeat(1, self.E, 1)
        for p in range(self.P):
            n = self.count(p)
            for e in range(1, self.E if n else 1):
                counts[p, e, :n] = torch.bincount(torch.randint(n, (n,), generator=gen), minlength=n).double()
        w = torch.zeros(self.P, self.E, F2, dtype=torch.float64)
        dd = d[:, None].expand(-1, self.E, -1, -1)  # [P, E, n, F2]
        m = counts.sum(-1).clamp_min(1.0)[..., None]  # answers per member
        eye = torch.eye(F2, dtype=torch.float64)
        for _ in range(self.newton_steps):
            z = (dd @ w[..., None]).squeeze(-1)  # [P, E, n]
            s = torch.sigmoid(z)
            grad = ((counts * (s - mu[:, None]))[..., None] * dd).sum(-2) / m + 2 * self.l2 * w
            hw = counts * s * (1 - s)
            hess = (dd.transpose(-1, -2) * hw[:, :, None]) @ dd / m[..., None] + 2 * self.l2 * eye
            w = w - torch.linalg.solve(hess, grad[..., None]).squeeze(-1)
        self.w, self.scale = w, scale
        z0 = (d @ w[:, 0, :, None]).squeeze(-1)
        decisive = valid * (mu != 0.5).double()
        acc = ((z0 > 0).double() == (mu > 0.5).double()).double() * decisive
        return float(acc.sum() / decisive.sum().clamp_min(1.0))

    @torch.no_grad()
    def member_scores(self, images: torch.Tensor) -> torch.Tensor:
        """Rewards ``[P, E, n]`` of images ``[P, n, 1, 28, 28]`` (0 before the first fit)."""
        P, n = images.shape[:2]
        if self.w is None:
            return torch.zeros(P, self.E, n)
        x = np.ascontiguousarray(images.reshape(P * n, 1, 28, 28).numpy())
        # a preference round scores the same writing twice (pair selection, then the reward):
        # its descriptors are measured once
        key = hashlib.blake2b(x.tobytes(), digest_size=16).digest()
        if self._last_phi[0] != key:
            self._last_phi = (key, self._phi(x, np.repeat(self.numerals, n)))
        phi = torch.as_tensor(self._last_phi[1]).reshape(P, n, -1)
        return ((phi / self.scale[:, None]) @ self.w.transpose(1, 2)).transpose(1, 2).float()

    def state_dict(self) -> dict:
        return {"w": self.w, "scale": self.scale, "pairs": self._pairs_state()}

    def load_state_dict(self, state: dict) -> None:
        self.w, self.scale = state["w"], state["scale"]
        self._load_pairs(state["pairs"])

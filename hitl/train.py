"""Algorithm 2 of paper 000 (with Algorithm 1 inside), driven by a TorchRL collector.

One :class:`Algorithm2` trains R independent runs in lockstep — e.g. ten users x ten numerals
plus the discriminator-only runs — with stacked networks (``hitl.networks``).  Per iteration i
(Algorithm 2, line numbers in comments):

    2-3   the collector writes N numerals per run: z ~ N(0, I), xi ~ N(G(z), Sigma), W(.)
    4-5   d_steps Adam steps on D, eq. 7 with label smoothing, each on d_batch real and written
          images (D is trained more often than G, section III-C, at the cost of one full step)
    6-9   if i > H and i mod S == 0: K pairs per preference run are shown to the run's user
          (Algorithm 1, lines 4-15), answers are committed to the log, H takes Adam steps (eq. 2)
    10-11 r_n = alpha H(x_n) + (1 - alpha) D(x_n), alpha from eq. 13 (eq. 12), plus (ours)
          beta r^ent_n, the entropy reward of the run's writing (``knn_entropy_reward``)
    12    one Adam step on G, eq. 11

Every random draw is keyed by (seed, iteration, stream), so a run resumed from a checkpoint
retraces the same numbers, and answers already in the log are not asked again.
"""
from __future__ import annotations

import json
import os
import zlib
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.modules import IndependentNormal, ProbabilisticActor

from hitl.config import HitlConfig
from hitl.feedback import FeedbackSource, Query, answer_all
from hitl.log import ComparisonLog, LoggedSource, quantize
from hitl.losses import DiscriminatorLoss, GeneratorLoss, alpha_schedule, combined_reward, knn_entropy_reward
from hitl.networks import ConvCritic, Generator
from sim.seeding import stream_seed
from hitl.preference import PreferenceLearner
from hitl.selection import active_pairs, random_pairs
from sim.datasets import DigitData, load_digits
from sim.env import WritingEnv


@dataclass(frozen=True)
class RunSpec:
    """One training run: a user's preference network (or none) for one numeral."""

    run: str  # unique name, e.g. "ada/3" or "nopref/3"
    numeral: int
    user: str = ""  # whose answers train H; "" for the discriminator-only framework
    preference: bool = True
    seed: int = 0


class _PolicyMean(torch.nn.Module):
    """Flat env batch ``[R * N, z]`` -> per-run G -> ``loc [R * N, N_p, 3]`` and ``scale``."""

    def __init__(self, generator: Generator, runs: int, sigma: float):
        super().__init__()
        self.generator, self.runs, self.sigma = generator, runs, sigma

    def forward(self, z):
        flat = z.shape[0]
        loc = self.generator(z.reshape(self.runs, flat // self.runs, -1)).reshape(flat, -1, 3)
        return loc, torch.full_like(loc, self.sigma)


def make_policy(generator: Generator, runs: int, sigma: float, action_spec=None) -> ProbabilisticActor:
    """The policy ``xi ~ N(G(z), Sigma)`` as a TorchRL ProbabilisticActor.  ``safe=False``: the
    raw sample is the action (the writer clips it), so its log-probability is exact."""
    module = TensorDictModule(_PolicyMean(generator, runs, sigma), in_keys=["z"], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"], spec=action_spec,
                              distribution_class=IndependentNormal,
                              distribution_kwargs={"event_dim": 2, "tanh_loc": False},
                              return_log_prob=True, safe=False)


def _standardize(r: torch.Tensor) -> torch.Tensor:
    """z-score each run's rewards within its batch (``[R, N]``); a constant row becomes 0."""
    return (r - r.mean(1, keepdim=True)) / (r.std(1, keepdim=True) + 1e-6)


def _adam(params, lr):
    return torch.optim.Adam(params, lr=lr, betas=(0.5, 0.999))


class Algorithm2:
    """R runs of Algorithm 2 trained together.  ``sources`` maps a user's name to its
    feedback source; with a ``log`` every answer is committed (and resumed from) there."""

    def __init__(self, specs: Sequence[RunSpec], sources: Mapping[str, FeedbackSource] | None = None,
                 cfg: HitlConfig | None = None, data: DigitData | None = None,
                 log: ComparisonLog | None = None, out_dir: str | Path | None = None,
                 progress: bool | int = False, writer_kwargs: dict | None = None, reward_model=None,
                 preference_model=None):
        self.cfg = cfg = cfg or HitlConfig()
        # r^HP of eq. 12 comes from H unless a reward model replaces it: a callable from the
        # preference runs' images [P, n, 1, 28, 28] to rewards [P, n] (e.g. an upper-bound
        # ablation with the users' true utilities; H still learns from the answers)
        self.reward_model = reward_model
        self.specs = list(specs)
        if not self.specs:
            raise ValueError("no runs to train")
        names = [s.run for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"run names must be unique; got {names}")
        self.R = len(self.specs)
        self.pref_idx = [r for r, s in enumerate(self.specs) if s.preference]
        sources = dict(sources or {})
        missing = sorted({self.specs[r].user for r in self.pref_idx} - set(sources))
        if missing:
            raise ValueError(f"no feedback source for user(s): {', '.join(missing)}")
        self.log = log
        self.sources = {u: (LoggedSource(s, log) if log is not None else s) for u, s in sources.items()}
        self.progress = progress
        self.out_dir = Path(out_dir) if out_dir is not None else None
        data = data or load_digits()
        self.real = [torch.as_tensor(data.of(s.numeral)) for s in self.specs]
        if any(len(x) == 0 for x in self.real):
            raise ValueError("the data set has no images of some numeral")

        # initial weights depend on (seed, numeral) only: runs of different users for the same
        # numeral and seed start from the same G and D, so what separates them is the feedback
        seeds = [stream_seed(s.seed, s.numeral) for s in self.specs]
        self.G = Generator(seeds, cfg.z_dim, cfg.N_p)
        self.D = ConvCritic(seeds, "D")
        # H and its answered pairs (Algorithm 1's data set D and M, accumulated per run): by
        # default the paper's CNN (an ensemble of cfg.ensemble); a factory
        # ``preference_model(seeds, specs)`` of the preference runs may put another model with
        # the AnsweredPairs interface in its place (e.g. DescriptorPreferenceLearner)
        self.pref = None
        if self.pref_idx:
            pseeds, pspecs = [seeds[r] for r in self.pref_idx], [self.specs[r] for r in self.pref_idx]
            self.pref = (PreferenceLearner(pseeds, cfg.ensemble, cfg.lr_H) if preference_model is None
                         else preference_model(pseeds, pspecs))
        self.opt_G = _adam(self.G.parameters(), cfg.lr_G)
        self.opt_D = _adam(self.D.parameters(), cfg.lr_D)
        self.loss_D = DiscriminatorLoss(self.D, (cfg.real_label_lo, cfg.real_label_hi),
                                        (cfg.fake_label_lo, cfg.fake_label_hi))
        self.loss_G = GeneratorLoss(self.G, cfg.Sigma, cfg.baseline)
        self.history: list[dict] = []
        self.iteration = 0
        self._writer_kwargs = writer_kwargs or {}
        self.env = WritingEnv(cfg.writer, batch_size=self.R * cfg.N, n_points=cfg.N_p, z_dim=cfg.z_dim,
                              numerals=np.repeat([s.numeral for s in self.specs], cfg.N),
                              writer_kwargs=self._writer_kwargs)
        self.policy = make_policy(self.G, self.R, cfg.Sigma, self.env.action_spec)
        if self.out_dir is not None and (self.out_dir / "checkpoint.pt").exists():
            self.load_checkpoint(self.out_dir / "checkpoint.pt")
        self._collector = None

    # -- collection (Algorithm 2, lines 2-3) -----------------------------------------------
    def _collect(self, i: int):
        cfg = self.cfg
        if self._collector is None:
            # the collector resets the env once when built: that draw is iteration i's noise
            self.env.set_seed(stream_seed(cfg.seed, i - 1, "z"))
            self._collector = Collector(self.env, self.policy, frames_per_batch=self.R * cfg.N,
                                        total_frames=-1, auto_register_policy_transforms=False)
            self._iter = iter(self._collector)
        self.env.set_seed(stream_seed(cfg.seed, i, "z"))  # noise of iteration i + 1
        torch.manual_seed(stream_seed(cfg.seed, i, "xi"))  # the policy's sampling
        td = next(self._iter).reshape(-1)
        R, N = self.R, cfg.N
        return dict(z=td["z"].reshape(R, N, -1), action=td["action"].reshape(R, N, cfg.N_p, 3),
                    image=td["next", "image"].reshape(R, N, 1, 28, 28))

    # -- one iteration ----------------------------------------------------------------------
    def step(self, i: int) -> dict:
        cfg, R, N = self.cfg, self.R, self.cfg.N
        batch = self._collect(i)
        images = batch["image"]
        metrics = {"iteration": i}

        # lines 4-5: the discriminator, eq. 7, trained d_steps times (section III-C)
        gen = torch.Generator().manual_seed(stream_seed(cfg.seed, i, "D"))
        m = cfg.d_batch_size
        for step in range(cfg.d_steps):
            idx = [torch.randint(len(x), (m,), generator=gen) for x in self.real]
            real = torch.stack([x[j] for x, j in zip(self.real, idx)])
            start = (step * m) % N  # the written images, split over the steps (wrapping round)
            fake = images[:, (torch.arange(m) + start) % N]
            out = self.loss_D(TensorDict(real=real, fake=fake), generator=gen)
            self.opt_D.zero_grad()
            out["loss_discriminator"].backward()
            self.opt_D.step()
        metrics.update(d_real=float(out["d_real"]), d_fake=float(out["d_fake"]))

        # lines 6-9: human-machine interaction and the preference network (Algorithm 1)
        if self.pref is not None and i > cfg.H and i % cfg.S == 0:
            metrics.update(self._preference_round(i, batch))

        # lines 10-11: combined reward, eq. 12 with alpha from eq. 13
        reward, alpha = self.reward(i, images)
        # line 12: the generator, eq. 11
        out_g = self.loss_G(TensorDict(z=batch["z"], action=batch["action"], reward=reward))
        self.opt_G.zero_grad()
        out_g["loss_generator"].backward()
        self.opt_G.step()
        metrics.update(alpha=alpha, empty=float(images.flatten(2).amax(-1).eq(0).float().mean()))
        self.history.append(metrics)
        return metrics

    @torch.no_grad()
    def reward(self, i: int, images: torch.Tensor) -> tuple[torch.Tensor, float]:
        """Algorithm 2, lines 10-11, for iteration i's writing ``[R, N, 1, 28, 28]``: per run
        ``r = alpha r^HP + (1 - alpha) r^D`` (eq. 12, alpha from eq. 13; ``r^D`` alone for the
        discriminator-only runs) plus ``beta r^ent`` (ours).  Returns (rewards ``[R, N]``, alpha)."""
        cfg = self.cfg
        alpha = alpha_schedule(i, cfg.T, start=cfg.H if cfg.alpha == "delayed" else 0)
        r_d = torch.sigmoid(self.D(images))
        r_hp = torch.zeros_like(r_d)
        if self.pref is not None and alpha > 0:  # alpha = 0: H's reward has no weight, skip it
            score = self.pref.scores if self.reward_model is None else self.reward_model
            r_hp[self.pref_idx] = torch.as_tensor(score(images[self.pref_idx]), dtype=r_d.dtype)
        # r^ent, the entropy of the run's writing (0 with diversity = 0: the paper)
        r_ent = knn_entropy_reward(images, cfg.diversity_k) if cfg.diversity > 0 else torch.zeros_like(r_d)
        if cfg.reward_scale == "standardized":
            r_d, r_hp, r_ent = _standardize(r_d), _standardize(r_hp), _standardize(r_ent)
        pref = torch.tensor([s.preference for s in self.specs])[:, None]
        # beta: with diversity_fade the preference runs' entropy weight fades as H's grows
        beta_pref = cfg.diversity * (1.0 - alpha) if cfg.diversity_fade else cfg.diversity
        reward = torch.where(pref, combined_reward(r_hp, r_d, alpha) + beta_pref * r_ent, r_d + cfg.diversity * r_ent)
        return reward, alpha

    def _preference_round(self, i: int, batch) -> dict:
        """Algorithm 1, lines 4-16, for every preference run at once."""
        cfg = self.cfg
        images, actions = batch["image"], batch["action"]
        queries: dict[str, list[tuple[int, Query]]] = defaultdict(list)
        if cfg.selection == "active":
            h_all = self.pref.member_scores(images[self.pref_idx])
        for p, r in enumerate(self.pref_idx):
            spec = self.specs[r]
            rng = np.random.default_rng(stream_seed(spec.seed, spec.run, i, "pairs"))
            pairs = (active_pairs(h_all[p], cfg.K, rng) if cfg.selection == "active"
                     else random_pairs(cfg.N, cfg.K, rng))
            for k, (a, b) in enumerate(pairs):
                q = Query(left=quantize(images[r, a]), right=quantize(images[r, b]), user=spec.user,
                          numeral=spec.numeral, iteration=i, run=spec.run, index=k,
                          extra={"left_traj": actions[r, a].numpy(), "right_traj": actions[r, b].numpy()})
                queries[spec.user].append((p, q))
        new: list[list[int]] = [[] for _ in self.pref_idx]
        answered = 0
        for user, items in queries.items():
            answers = answer_all(self.sources[user], [q for _, q in items])
            for (p, q), ans in zip(items, answers):
                answered += 1
                if ans.mu is None:  # Algorithm 1, line 14: Neither -> abandon the pair
                    continue
                new[p].append(self.pref.count(p))
                self.pref.add(p, q.left, q.right, ans.mu)
        gen = torch.Generator().manual_seed(stream_seed(cfg.seed, i, "H"))
        acc = self.pref.fit(cfg.h_steps, cfg.h_batch, gen, only=None if cfg.h_replay else new)
        return {"answers": answered, "h_accuracy": acc}

    # -- the whole loop ------------------------------------------------------------------
    def train(self, until: int | None = None, on_iteration=None) -> "Algorithm2":
        cfg = self.cfg
        until = cfg.T if until is None else min(until, cfg.T)
        it = range(self.iteration, until)
        bar = None
        if self.progress is not False and self.progress is not None:
            from tqdm import tqdm

            pos = self.progress if type(self.progress) is int else None  # stacked bars, one per process
            bar = tqdm(it, desc=f"Algorithm 2 ({self.R} runs)", leave=False, initial=self.iteration, total=cfg.T,
                       position=pos, mininterval=2.0)
            it = bar
        for i in it:
            m = self.step(i)
            self.iteration = i + 1
            if bar is not None:
                bar.set_postfix(d_fake=f"{m['d_fake']:.2f}", alpha=f"{m['alpha']:.2f}")
            if self.out_dir is not None and (self.iteration % cfg.checkpoint_every == 0 or self.iteration == cfg.T):
                self.save_checkpoint(self.out_dir / "checkpoint.pt")
            if on_iteration is not None:
                on_iteration(self, i)
        return self

    # -- using the trained runs ------------------------------------------------------------
    @torch.no_grad()
    def sample(self, n: int, seed: int = 0, mean: bool = False):
        """Writing of every run: ``n`` numerals each, ``xi ~ N(G(z), Sigma)`` (or the mean).
        Returns images ``[R, n, 1, 28, 28]`` and trajectories ``[R, n, N_p, 3]``."""
        gen = torch.Generator().manual_seed(stream_seed(seed, "sample"))
        z = torch.randn(self.R, n, self.cfg.z_dim, generator=gen)
        loc = self.G(z)
        xi = loc if mean else loc + self.cfg.Sigma * torch.randn(loc.shape, generator=gen)
        images = self.env.writer.write(xi.reshape(-1, self.cfg.N_p, 3)).images
        return torch.from_numpy(images).reshape(self.R, n, 1, 28, 28), xi

    def preference_scores(self, images: torch.Tensor) -> torch.Tensor:
        """H's reward (ensemble mean) of images ``[P, n, 1, 28, 28]`` for each preference run."""
        return self.pref.scores(images)

    # -- checkpoints ----------------------------------------------------------------------
    def _identity(self) -> str:
        return json.dumps({"config": asdict(self.cfg), "specs": [asdict(s) for s in self.specs]}, sort_keys=True)

    def save_checkpoint(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {
            "identity": self._identity(), "iteration": self.iteration, "history": json.dumps(self.history),
            "G": self.G.state_dict(), "D": self.D.state_dict(), "opt_G": self.opt_G.state_dict(),
            "opt_D": self.opt_D.state_dict(),
        }
        if self.pref is not None:
            state["H"] = self.pref.state_dict()
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        torch.save(state, tmp)
        os.replace(tmp, path)  # atomic: a crash leaves the previous checkpoint intact

    def load_checkpoint(self, path: str | Path) -> None:
        state = torch.load(path, weights_only=True)
        if state["identity"] != self._identity():
            raise ValueError(f"{path} was written by a different configuration or set of runs; "
                             "use another output folder or the same settings")
        self.G.load_state_dict(state["G"])
        self.D.load_state_dict(state["D"])
        self.opt_G.load_state_dict(state["opt_G"])
        self.opt_D.load_state_dict(state["opt_D"])
        if self.pref is not None:
            self.pref.load_state_dict(state["H"])
        self.iteration = int(state["iteration"])
        self.history = json.loads(state["history"])
        self._collector = None

    def close(self):
        if self._collector is not None:
            self._collector.shutdown()
        self.env.close()


def train_run(source: FeedbackSource | None, numeral: int, cfg: HitlConfig | None = None,
              seed: int = 0, data: DigitData | None = None, log: ComparisonLog | None = None,
              out_dir=None, progress: bool = False) -> Algorithm2:
    """One user, one numeral (``source=None``: the framework without preference network)."""
    pref = source is not None
    spec = RunSpec(run=f"{source.name if pref else 'nopref'}/{numeral}/seed{seed}", numeral=numeral,
                   user=source.name if pref else "", preference=pref, seed=seed)
    algo = Algorithm2([spec], {source.name: source} if pref else {}, cfg, data, log, out_dir, progress)
    return algo.train()

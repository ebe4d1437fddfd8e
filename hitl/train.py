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
from dataclasses import asdict
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector

from hitl.clock import PartClock
from hitl.config import HitlConfig
from hitl.feedback import FeedbackSource
from hitl.log import ComparisonLog, LoggedSource
from hitl.losses import (DiscriminatorLoss, GeneratorLoss, alpha_schedule, combined_reward, knn_entropy_reward,
                         pessimistic_reward, standardize_rewards)
from hitl.networks import ConvCritic, Generator, adam
from hitl.policy import make_policy, sample_actions
from hitl.preference import PreferenceLearner, PreferenceModelFactory
from hitl.preference_round import Asker, PreferenceRound
from hitl.runs import RunSpec, describe_runs
from sim.datasets import DigitData, load_digits
from sim.env import WritingEnv
from sim.seeding import numpy_rng, stream_seed, torch_generator


# The collector's batch, reshaped to [R, N] (runs x numerals), is the TensorDict every loss reads:
#   "z" [R, N, z_dim], "action" [R, N, N_p, 3] (the raw samples), ("next", "image") [R, N, 1, 28, 28],
#   and "reward" [R, N], set at training time from the current D and H (eq. 12).
IMAGE = ("next", "image")
PROGRESS_EVERY = 50  # iterations between progress lines when stderr is not a terminal


def checkpoint_identity(cfg: HitlConfig, specs) -> str:
    """What a checkpoint of Algorithm 2 is bound to: the settings and the runs."""
    return json.dumps({"config": cfg.identity(), "specs": [asdict(s) for s in specs]}, sort_keys=True)


def read_checkpoint(path: str | Path, identity: str) -> dict:
    """A checkpoint's state, refused (``sim.files.Refused``, one line) unless it is one this code
    reads, written under ``identity`` (:func:`checkpoint_identity`)."""
    from sim.files import Refused

    try:
        state = torch.load(path, weights_only=True)
        if not isinstance(state, dict) or not isinstance(state.get("identity"), str):
            raise TypeError("not a checkpoint of Algorithm 2")
    except OSError:
        raise
    except Exception as exc:  # torch refuses it (and would advise unsafe loading): say it in one line
        raise Refused(f"{path} is not a checkpoint this code can read ({type(exc).__name__}); move it away "
                      "or use another output folder") from None
    if state["identity"] != identity:
        raise Refused(f"{path} was written by a different configuration or set of runs; "
                      "use another output folder or the same settings")
    return state


class Algorithm2:
    """R runs of Algorithm 2 trained together.  ``sources`` maps a user's name to its
    feedback source; with a ``log`` every answer is committed (and resumed from) there."""

    def __init__(self, specs: Sequence[RunSpec], sources: Mapping[str, FeedbackSource] | None = None,
                 cfg: HitlConfig | None = None, data: DigitData | None = None,
                 log: ComparisonLog | None = None, out_dir: str | Path | None = None,
                 progress: bool | int = False, writer_kwargs: dict | None = None, reward_model=None,
                 preference_model: PreferenceModelFactory | None = None):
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
        # ``preference_model(seeds, specs)`` of the preference runs may put any PreferenceModel
        # in its place (e.g. DescriptorPreferenceLearner)
        self.pref = None
        self.preference_round = None
        if self.pref_idx:
            pseeds, pspecs = [seeds[r] for r in self.pref_idx], [self.specs[r] for r in self.pref_idx]
            self.pref = (PreferenceLearner.of(pseeds, cfg) if preference_model is None
                         else preference_model(pseeds, pspecs))
            self.preference_round = PreferenceRound(
                self.pref, self.sources, [Asker(s.run, s.user, s.numeral) for s in pspecs], cfg.K, cfg.selection,
                cfg.h_steps, cfg.h_batch, cfg.h_replay)
        self.opt_G = adam(self.G.parameters(), cfg.lr_G)
        self.opt_D = adam(self.D.parameters(), cfg.lr_D)
        self.loss_D = DiscriminatorLoss(self.D, (cfg.real_label_lo, cfg.real_label_hi),
                                        (cfg.fake_label_lo, cfg.fake_label_hi))
        self.history: list[dict] = []
        # pair_pool > 1: the preference runs' writing of the iterations since the last round,
        # iteration -> (8-bit images [P, N, 1, 28, 28], trajectories [P, N, N_p, 3])
        self._pair_pool: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        self.last_losses: dict[str, torch.Tensor] = {}  # the last iteration's losses per run (see step)
        self.iteration = 0
        # CPU seconds per part of Algorithm 2 (collect, discriminator, preference, reward,
        # generator), for the speed report and the study's cost
        self.clock = PartClock()
        self._writer_kwargs = writer_kwargs or {}
        self.env = WritingEnv(cfg.writer, batch_size=self.R * cfg.N, n_points=cfg.N_p, z_dim=cfg.z_dim,
                              numerals=np.repeat([s.numeral for s in self.specs], cfg.N),
                              writer_kwargs=self._writer_kwargs)
        # the policy xi ~ N(G(z), Sigma): the collector writes with it, eq. 11's loss scores with it
        self.policy = make_policy(self.G, self.R, cfg.Sigma, self.env.action_spec)
        self.loss_G = GeneratorLoss(self.policy, cfg.baseline)
        if self.out_dir is not None and (self.out_dir / "checkpoint.pt").exists():
            self.load_checkpoint(self.out_dir / "checkpoint.pt")
        self._collector = None

    # -- collection (Algorithm 2, lines 2-3) -----------------------------------------------
    def _collect(self, i: int) -> TensorDictBase:
        """Iteration i's batch from the collector, as a TensorDict ``[R, N]`` (keys above)."""
        cfg = self.cfg
        if self._collector is None:
            # the collector resets the env once when built: that draw is iteration i's noise
            self.env.set_seed(stream_seed(cfg.seed, i - 1, "z"))
            # one env step is one batch: the batch is consumed within its iteration, so the
            # collector may hand back its own buffer (return_same_td) and skip trajectory ids
            self._collector = Collector(self.env, self.policy, frames_per_batch=self.R * cfg.N,
                                        total_frames=-1, auto_register_policy_transforms=False,
                                        return_same_td=True, track_traj_ids=False)
            self._iter = iter(self._collector)
        self.env.set_seed(stream_seed(cfg.seed, i, "z"))  # noise of iteration i + 1
        # the policy's sampling (the CPU generator alone: torch.manual_seed would also queue
        # seeds for CUDA, XPU and MTIA, formatting a stack trace each time, 1 ms per iteration)
        torch.default_generator.manual_seed(stream_seed(cfg.seed, i, "xi"))
        return next(self._iter).reshape(self.R, cfg.N)

    # -- one iteration ----------------------------------------------------------------------
    def step(self, i: int) -> dict:
        cfg, N, clock = self.cfg, self.cfg.N, self.clock
        with clock("collect"):
            batch = self._collect(i)
        images = batch[IMAGE]
        metrics = {"iteration": i}

        # lines 4-5: the discriminator, eq. 7, trained d_steps times (section III-C)
        with clock("discriminator"):
            gen = torch_generator(cfg.seed, i, "D")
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
        # this iteration's losses per run, for the training curves (``hitl.curves``); not
        # in the history (nor so in the checkpoint)
        self.last_losses = {"D": out["loss_discriminator_per_run"]}

        # lines 6-9: human-machine interaction and the preference network (Algorithm 1)
        if self.preference_round is not None and cfg.pair_pool > 1:
            self._remember_for_pairs(i, batch)
        if self.preference_round is not None and i > cfg.H and i % cfg.S == 0:
            with clock("preference"):
                metrics.update(self._preference_round(i, batch))
            if getattr(self.pref, "last_loss", None) is not None:
                self.last_losses["H"] = self.pref.last_loss

        # lines 10-11: combined reward, eq. 12 with alpha from eq. 13
        with clock("reward"):
            reward, alpha = self.reward(i, images)
            batch.set("reward", reward)
        # line 12: the generator, eq. 11
        with clock("generator"):
            out_g = self.loss_G(batch)
            self.opt_G.zero_grad()
            out_g["loss_generator"].backward()
            self.opt_G.step()
        self.last_losses["G"] = out_g["loss_generator_per_run"]
        metrics.update(alpha=alpha, empty=float(images.flatten(2).amax(-1).eq(0).float().mean()))
        self.history.append(metrics)
        return metrics

    @torch.no_grad()
    def reward(self, i: int, images: torch.Tensor) -> tuple[torch.Tensor, float]:
        """Algorithm 2, lines 10-11, for iteration i's writing ``[R, N, 1, 28, 28]``: per run
        ``r = alpha r^HP + (1 - alpha) r^D`` (eq. 12, alpha from eq. 13; ``r^D`` alone for the
        discriminator-only runs) plus ``beta r^ent`` (ours).  Returns (rewards ``[R, N]``, alpha)."""
        cfg = self.cfg
        alpha = min(alpha_schedule(i, cfg.T, start=cfg.H if cfg.alpha == "delayed" else 0), cfg.alpha_max)
        r_d = torch.sigmoid(self.D(images))
        r_hp = torch.zeros_like(r_d)
        if self.pref is not None and alpha > 0:  # alpha = 0: H's reward has no weight, skip it
            score = self.preference_scores if self.reward_model is None else self.reward_model
            r_hp[self.pref_idx] = torch.as_tensor(score(images[self.pref_idx]), dtype=r_d.dtype)
        # r^ent, the entropy of the run's writing (0 with diversity = 0: the paper)
        r_ent = knn_entropy_reward(images, cfg.diversity_k) if cfg.diversity > 0 else torch.zeros_like(r_d)
        if cfg.reward_scale == "standardized":
            r_d, r_ent = standardize_rewards(r_d), standardize_rewards(r_ent)
            r_hp = standardize_rewards(r_hp, cfg.h_std_floor)
        pref = torch.tensor([s.preference for s in self.specs])[:, None]
        # beta: with diversity_fade the preference runs' entropy weight fades as H's grows
        beta_pref = cfg.diversity * (1.0 - alpha) if cfg.diversity_fade else cfg.diversity
        reward = torch.where(pref, combined_reward(r_hp, r_d, alpha) + beta_pref * r_ent, r_d + cfg.diversity * r_ent)
        return reward, alpha

    def _preference_round(self, i: int, batch: TensorDictBase) -> dict:
        """Algorithm 1, lines 4-17, for every preference run at once (``hitl.preference_round``).
        The pairs come from this iteration's batch (line 5), with ``pair_pool`` > 1 from the
        writing of the last ``pair_pool`` iterations (``_remember_for_pairs``), with
        ``query_sigma`` > 0 from writing of their own (``_query_writing``)."""
        cfg, idx = self.cfg, self.pref_idx
        rngs = [numpy_rng(self.specs[r].seed, self.specs[r].run, i, "pairs") for r in idx]
        fit_generator = torch_generator(cfg.seed, i, "H")
        rounds = cfg.rounds
        if cfg.query_sigma > 0:  # (HitlConfig allows one of query_sigma and pair_pool)
            images, trajectories = self._query_writing(i)
        elif cfg.pair_pool > 1:
            kept = [self._pair_pool.pop(j) for j in sorted(self._pair_pool)]
            images = torch.cat([u8.float() / 255 for u8, _ in kept], dim=1)
            trajectories = torch.cat([t for _, t in kept], dim=1)
        else:
            images, trajectories = batch[IMAGE][idx], batch["action"][idx]
        return self.preference_round(i, images, rngs, fit_generator, trajectories=trajectories,
                                     round_index=rounds.index(i), rounds=len(rounds))

    @torch.no_grad()
    def _query_writing(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``query_sigma`` > 0: what round i's pairs are chosen among instead of the batch, N
        numerals per preference run written ``xi ~ N(G(z), query_sigma^2 I)`` with G as it is
        now, on a random stream of their own (the training streams are untouched).  Returns
        images ``[P, N, 1, 28, 28]`` and trajectories ``[P, N, N_p, 3]``."""
        cfg, idx = self.cfg, self.pref_idx
        gen = torch_generator(cfg.seed, i, "query")
        z = torch.randn(self.R, cfg.N, cfg.z_dim, generator=gen)
        loc = self.G(z)[idx]
        xi = loc + cfg.query_sigma * torch.randn(loc.shape, generator=gen)
        images = self.env.writer.write(xi.reshape(-1, cfg.N_p, 3)).images
        return torch.from_numpy(images).reshape(len(idx), cfg.N, 1, 28, 28), xi

    def _remember_for_pairs(self, i: int, batch: TensorDictBase) -> None:
        """Keep iteration i's writing of the preference runs if the next preference round
        chooses its pairs among it (``pair_pool``: that round's iteration and the
        ``pair_pool - 1`` before it), as 8 bits, what the user is shown of it anyway."""
        cfg = self.cfg
        nxt = i + (-i) % cfg.S  # the next iteration with i mod S = 0 ...
        while nxt <= cfg.H:  # ... and i > H (Algorithm 2, line 6)
            nxt += cfg.S
        if nxt >= cfg.T or nxt - i >= cfg.pair_pool:
            return
        x = batch[IMAGE][self.pref_idx]
        u8 = torch.round(x.clamp(0, 1) * 255).to(torch.uint8)
        self._pair_pool[i] = (u8, batch["action"][self.pref_idx].clone())

    # -- the whole loop ------------------------------------------------------------------
    def train(self, until: int | None = None, on_iteration=None) -> "Algorithm2":
        cfg = self.cfg
        until = cfg.T if until is None else min(until, cfg.T)
        it = range(self.iteration, until)
        bar, mode = None, "quiet"
        if self.progress is not False and self.progress is not None:
            from sim.progress import display_mode

            mode = display_mode()
        if mode == "bar":
            from tqdm import tqdm

            pos = self.progress if type(self.progress) is int else None  # stacked bars, one per process
            bar = tqdm(it, desc=f"Algorithm 2, {self.describe()}", leave=False, initial=self.iteration, total=cfg.T,
                       position=pos, mininterval=2.0)
            it = bar
        for i in it:
            m = self.step(i)
            self.iteration = i + 1
            if bar is not None:
                bar.set_postfix(d_fake=f"{m['d_fake']:.2f}", alpha=f"{m['alpha']:.2f}")
            elif mode == "lines" and (self.iteration % PROGRESS_EVERY == 0 or self.iteration == cfg.T):
                from sim.progress import stamp_line

                stamp_line(f"Algorithm 2, {self.describe()}: iteration {self.iteration}/{cfg.T}, "
                           f"D(fake) {m['d_fake']:.2f}, alpha {m['alpha']:.2f}")
            if self.out_dir is not None and (self.iteration % cfg.checkpoint_every == 0 or self.iteration == cfg.T):
                self.save_checkpoint(self.out_dir / "checkpoint.pt")
            if on_iteration is not None:
                on_iteration(self, i)
        return self

    def describe(self) -> str:
        """The runs in words: ``"12 runs (users Ada, Ben; numerals 3, 8; seeds 0, 1)"``."""
        return describe_runs(self.specs)

    # -- using the trained runs ------------------------------------------------------------
    @torch.no_grad()
    def sample(self, n: int, seed: int = 0, mean: bool = False, stream: str = "sample"):
        """Writing of every run: ``n`` numerals each, ``xi ~ N(G(z), Sigma)`` (or the mean), drawn
        on the random stream ``(seed, stream)`` (e.g. evaluation samples and held-out writing are
        two streams of one seed).  Returns images ``[R, n, 1, 28, 28]`` and trajectories
        ``[R, n, N_p, 3]``."""
        gen = torch_generator(seed, stream)
        z = torch.randn(self.R, n, self.cfg.z_dim, generator=gen)
        xi = sample_actions(self.policy, z, gen, mean=mean)
        images = self.env.writer.write(xi.reshape(-1, self.cfg.N_p, 3)).images
        return torch.from_numpy(images).reshape(self.R, n, 1, 28, 28), xi

    def preference_scores(self, images: torch.Tensor) -> torch.Tensor:
        """H's reward r^HP of images ``[P, n, 1, 28, 28]`` for each preference run: the ensemble's
        mean, or with ``pessimism`` k its mean - k std (``hitl.losses.pessimistic_reward``)."""
        if self.cfg.pessimism > 0:
            return pessimistic_reward(self.pref.member_scores(images), self.cfg.pessimism)
        return self.pref.scores(images)

    # -- checkpoints ----------------------------------------------------------------------
    def _identity(self) -> str:
        return checkpoint_identity(self.cfg, self.specs)

    def save_checkpoint(self, path: str | Path) -> None:
        import io

        from sim.files import private_dir, write_atomic

        path = Path(path)
        private_dir(path.parent)
        state = {
            "identity": self._identity(), "iteration": self.iteration, "history": json.dumps(self.history),
            "G": self.G.state_dict(), "D": self.D.state_dict(), "opt_G": self.opt_G.state_dict(),
            "opt_D": self.opt_D.state_dict(),
        }
        if self.pref is not None:
            state["H"] = self.pref.state_dict()
        if self._pair_pool:  # the writing the next round's pairs are chosen among (pair_pool > 1)
            state["pair_pool"] = {str(j): {"images": u8, "actions": a} for j, (u8, a) in self._pair_pool.items()}
        buffer = io.BytesIO()  # serialised in memory: a full disk fails the write below with an OSError
        torch.save(state, buffer)
        # owner-only, atomic: a crash or a full disk leaves the previous checkpoint intact and no temp file
        write_atomic(path, buffer.getvalue(), private=True)

    def load_checkpoint(self, path: str | Path) -> None:
        state = read_checkpoint(path, self._identity())
        self.G.load_state_dict(state["G"])
        self.D.load_state_dict(state["D"])
        self.opt_G.load_state_dict(state["opt_G"])
        self.opt_D.load_state_dict(state["opt_D"])
        if self.pref is not None:
            self.pref.load_state_dict(state["H"])
        self.iteration = int(state["iteration"])
        self.history = json.loads(state["history"])
        self._pair_pool = {int(j): (v["images"], v["actions"]) for j, v in state.get("pair_pool", {}).items()}
        self._collector = None

    def close(self):
        if self._collector is not None:
            self._collector.shutdown()
        self.env.close()


def train_run(source: FeedbackSource | None, numeral: int, cfg: HitlConfig | None = None,
              seed: int = 0, data: DigitData | None = None, log: ComparisonLog | None = None,
              out_dir=None, progress: bool = False) -> Algorithm2:
    """One user, one numeral (``source=None``: the framework without preference network)."""
    spec = RunSpec.of(source.name if source is not None else "", numeral, seed)
    algo = Algorithm2([spec], {source.name: source} if source is not None else {}, cfg, data, log, out_dir, progress)
    return algo.train()

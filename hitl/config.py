"""Hyperparameters of Algorithms 1 and 2 (paper 000, section IV-A) in one dataclass (overridden
from a file and the command line by ``sim.config``).

Paper defaults: ``T=800, H=500, S=10, K=10, N=64, N_p=6, Sigma=I``.  Where the paper is weak we
default to a better variant and keep the faithful one selectable (``HitlConfig.paper()``):

* ``alpha="delayed"``: eq. 13's ``alpha = i/T`` gives weight 0.6 to an *untrained* H at
  i = H = 500 (H learns only from then on), so G follows a random network for hundreds of
  iterations; ``delayed`` keeps alpha = 0 until H starts and ramps it to 1 at T.
* ``reward_scale="standardized"``: eq. 12 adds D's probability (0..1) to H's unbounded logit;
  we z-score each reward within the run's batch first, so alpha really sets their weights.
* ``baseline="mean"``: eq. 11 has no baseline; the batch-mean baseline cuts the variance of
  the policy gradient (REINFORCE with a baseline) at no cost in bias to speak of.
* ``diversity=0.5``: every run of the paper's G mode-collapses (G ignores z; Sigma = I is about
  one pixel of jitter), so two seeds of one user land on different glyphs and the D-only model
  never finds the hard numerals.  We add ``beta`` times a particle (k-nearest-neighbour)
  estimate of the entropy of the run's writing to the reward (``hitl.losses.knn_entropy_reward``,
  standardised like the others), i.e. eq. 11 maximises ``E[r] + beta H(p_G)``.  With
  ``diversity_fade`` (default) a preference run's beta fades to 0 as alpha rises, so that at T
  its reward is H's alone, as in eq. 12: the entropy keeps the D-only phase from collapsing and
  then gives way to the user's taste (measured: results/ablations/).
* ``h_steps=20, h_replay=True``: Algorithm 1 takes one Adam step on the K new pairs each time
  (29 steps in a whole run); we take 20 steps on minibatches of 32 of every answer so far.
* ``alpha_max=0.7``: eq. 13 takes alpha to 1, where G's reward is H's alone and nothing in it
  knows what handwriting looks like, so G drifts to whatever H mis-scores; we keep alpha <= 0.7
  (D keeps 0.3 of the reward, a floor on D's weight as RLHF keeps a KL term to its reference).
  Measured at full scale: results/ablations/.
* ``selection="active", ensemble=3``: Algorithm 1 line 5 picks the K pairs at random; we pick
  the pairs the three bootstrapped preference networks disagree on most, and reward G with
  their mean (an ensemble is harder for G to exploit than one network).
* ``pair_pool=1`` (the paper's line 5; an option of ours above 1): a round's pairs come from the
  N images of its own iteration; with ``pair_pool = k`` they are chosen among the writing of
  its iteration and the ``k - 1`` before it (``k N`` images, kept as the 8 bits a user is shown),
  so that a generator that writes nearly one glyph per batch still offers pairs that differ.
* ``query_sigma=0`` (the paper's line 5; an option of ours above 0): with ``query_sigma = s`` a
  round's pairs are chosen among N numerals written for the query alone, ``xi ~ N(G(z), s^2 I)``
  on a stream of their own, instead of the iteration's batch (written with ``Sigma``): the
  user compares wider variations around what G writes now (an exploration policy for queries,
  as preference-based RL separates the query distribution from the training policy).
"""
from __future__ import annotations

from dataclasses import dataclass

from sim.config import ConfigError
from sim.seeding import seed_error
from sim.trajectory import XY_MAX


@dataclass
class HitlConfig:
    T: int = 800  # iterations of Algorithm 2
    H: int = 500  # iteration at which human-machine interaction starts
    S: int = 10  # interval between human selections
    K: int = 10  # pairs shown per selection round (Algorithm 1)
    N: int = 64  # batch size: numerals written per iteration
    N_p: int = 6  # trajectory points (eq. 4)
    Sigma: float = 1.0  # policy covariance Sigma = Sigma * I (paper: identity)
    z_dim: int = 10  # G's input noise
    lr_G: float = 1e-3  # G's Adam learning rate
    lr_D: float = 2e-4  # D's Adam learning rate
    lr_H: float = 1e-3  # H's Adam learning rate
    d_steps: int = 2  # D trained more often than G (section III-C, method 3)
    d_batch: int = 0  # real and written images per D step; 0: N / d_steps (the N written split over the steps)
    real_label_lo: float = 0.7  # label smoothing (section III-C, method 2)
    real_label_hi: float = 1.2  # upper end of the real images' smoothed labels
    fake_label_lo: float = 0.0  # lower end of the written images' smoothed labels
    fake_label_hi: float = 0.3  # upper end of the written images' smoothed labels
    alpha: str = "delayed"  # "paper" (eq. 13: i/T) or "delayed" (0 until H, then to 1 at T)
    reward_scale: str = "standardized"  # "paper" (raw H and D) or "standardized"
    baseline: str = "mean"  # "none" (eq. 11) or "mean"
    h_steps: int = 20  # Adam steps on H per selection round (paper: 1)
    h_batch: int = 32  # minibatch of answered pairs per H step
    h_replay: bool = True  # train H on every answer so far (paper: only the K new ones)
    h_weight_decay: float = 0.0  # H's decoupled weight decay (AdamW; ours, 0: off)
    h_shift: int = 0  # H's training images shifted by up to this many pixels (augmentation; ours, 0: off)
    diversity: float = 0.5  # beta: weight of the kNN entropy reward added to eq. 12 (paper: 0)
    diversity_k: int = 3  # its k-th nearest neighbour within the run's batch
    diversity_fade: bool = True  # preference runs: beta (1 - alpha), the entropy reward gives way to H's
    selection: str = "active"  # "random" (Algorithm 1, line 5), "active" (ensemble disagreement) or MODULE:RULE
    ensemble: int = 3  # preference networks per run (>= 2 for active selection); r^HP is their mean
    pair_pool: int = 1  # pairs chosen among the writing of the last pair_pool iterations (ours; 1: this batch, line 5)
    query_sigma: float = 0.0  # pairs among N numerals written xi ~ N(G(z), query_sigma^2 I) (ours; 0: this batch, line
    #                           5)
    pessimism: float = 0.0  # r^HP = ensemble mean - pessimism * ensemble std (ours, 0: the mean)
    alpha_max: float = 0.7  # eq. 12's alpha never above this: D keeps 1 - alpha_max of the reward (ours; paper: 1)
    h_std_floor: float = 0.0  # standardized r^HP divided by max(its batch std, this), in H's logit units (ours, 0:
    #                           z-score)
    writer: str = "fast"  # "fast" or "arm"
    checkpoint_every: int = 50  # iterations between a run's checkpoints (a resumed run starts from the last)
    seed: int = 0  # seed of each iteration's noise and minibatches (a run's networks and pairs follow its training
    #                seed)

    def __post_init__(self):
        self.validate()

    def validate(self):
        choices = dict(alpha=("paper", "delayed"), reward_scale=("paper", "standardized"),
                       baseline=("none", "mean"), writer=("fast", "arm"))
        for name, ok in choices.items():
            if getattr(self, name) not in ok:
                raise ConfigError(f"{name} must be one of {', '.join(ok)}; got {getattr(self, name)!r}")
        from hitl.selection import check_selection

        check_selection(self.selection)  # by name, or a rule that imports
        why = seed_error(self.seed, "seed")
        if why:
            raise ConfigError(why)
        for name in ("T", "S", "K", "N", "N_p", "z_dim", "d_steps", "h_steps", "h_batch", "ensemble",
                     "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1; got {getattr(self, name)}")
        if not 0 <= self.H < self.T:
            raise ConfigError(f"H must satisfy 0 <= H < T; got H={self.H}, T={self.T}")
        if 2 * self.K > self.N:
            raise ConfigError(f"K={self.K} pairs without replacement need N >= 2K; got N={self.N}")
        if not 0 <= self.d_batch <= self.N:
            raise ConfigError(f"d_batch={self.d_batch} must lie in [0, N={self.N}] (0: N / d_steps)")
        if self.diversity < 0:
            raise ConfigError(f"diversity must be >= 0; got {self.diversity}")
        if not 1 <= self.diversity_k < self.N:
            raise ConfigError(f"diversity_k must satisfy 1 <= diversity_k < N={self.N}; got {self.diversity_k}")
        if self.Sigma <= 0:
            raise ConfigError(f"Sigma must be positive; got {self.Sigma}")
        for name in ("lr_G", "lr_D", "lr_H"):
            if not 0 < getattr(self, name) < float("inf"):  # NaN fails too
                raise ConfigError(f"{name} must be a positive finite learning rate; got {getattr(self, name)}")
        for kind in ("real", "fake"):  # label smoothing draws from [lo, hi] (section III-C, method 2)
            lo, hi = getattr(self, f"{kind}_label_lo"), getattr(self, f"{kind}_label_hi")
            if not lo <= hi:
                raise ConfigError(f"{kind}_label_lo must be <= {kind}_label_hi; got {lo} > {hi}")
        if not 0 <= self.h_weight_decay < float("inf"):
            raise ConfigError(f"h_weight_decay must be >= 0 and finite; got {self.h_weight_decay}")
        if not 0 <= self.h_shift <= 4:
            raise ConfigError(f"h_shift must be 0..4 pixels; got {self.h_shift}")
        if not 0 <= self.pessimism < float("inf"):
            raise ConfigError(f"pessimism must be >= 0 and finite; got {self.pessimism}")
        if self.pessimism > 0 and self.ensemble < 2:
            raise ConfigError("pessimism needs an ensemble of at least 2 preference networks (their spread)")
        if not 0 <= self.h_std_floor < float("inf"):
            raise ConfigError(f"h_std_floor must be >= 0 and finite; got {self.h_std_floor}")
        if not 0 < self.alpha_max <= 1:
            raise ConfigError(f"alpha_max must lie in (0, 1]; got {self.alpha_max}")
        if not 1 <= self.pair_pool <= self.S:
            raise ConfigError(f"pair_pool={self.pair_pool} must lie in [1, S={self.S}]: the iterations since the "
                              "last preference round whose writing the pairs are chosen from")
        if not 0 <= self.query_sigma <= XY_MAX:
            raise ConfigError(f"query_sigma must lie in [0, {XY_MAX:g}] (board units; 0: the iteration's own batch); "
                              f"got {self.query_sigma}")
        if self.query_sigma > 0 and self.pair_pool > 1:
            raise ConfigError("query_sigma and pair_pool both choose where a round's pairs come from; set one of them")
        if self.selection == "active" and self.ensemble < 2:
            raise ConfigError("active selection needs an ensemble of at least 2 preference networks")

    # options added after studies, checkpoints and answer logs were first recorded, with the
    # value at which each changes nothing: left out of ``identity`` there, so what was
    # recorded before an option existed still matches settings that leave it off
    LATER_OPTIONS = {"query_sigma": 0.0}

    def identity(self) -> dict:
        """The settings a checkpoint, an answer log or a study is recorded under: every field,
        but a later option (``LATER_OPTIONS``) only where it is on."""
        from dataclasses import asdict

        return {k: v for k, v in asdict(self).items()
                if not (k in self.LATER_OPTIONS and v == self.LATER_OPTIONS[k])}

    @classmethod
    def paper(cls, **overrides) -> "HitlConfig":
        """The faithful variant of paper 000 (eq. 11-13, Algorithm 1 as printed)."""
        base = dict(alpha="paper", reward_scale="paper", baseline="none", h_steps=1, h_replay=False, diversity=0.0,
                    diversity_fade=False, selection="random", ensemble=1, alpha_max=1.0)
        return cls(**{**base, **overrides})

    @property
    def d_batch_size(self) -> int:
        return self.d_batch or max(self.N // self.d_steps, 1)

    @property
    def rounds(self) -> list[int]:
        """The iterations with a preference round (Algorithm 2, line 6): i > H and i mod S = 0."""
        return [i for i in range(self.T) if i > self.H and i % self.S == 0]

    @property
    def queries_per_run(self) -> int:
        """Pairs asked per run: K per round."""
        return self.K * len(self.rounds)

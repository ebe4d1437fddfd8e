"""The offline preference benchmark: preference models compared on logged answers, without
retraining any generator.

``python -m studies.preference_bench --log runs/ten_users/comparisons.sqlite`` reads every run of
a comparison log (a finished study's, or a person's ``python -m hitl.ask`` sessions), holds out
every ``holdout_every``-th answer of each run, trains each registered preference model on the
rest the way Algorithm 2 does (the answers of each iteration's round added, then ``fit``: paper
000 Algorithm 1, line 16) and scores it on the held-out pairs:

* **accuracy**: agreement with the held-out decisive answers (Left / Right), a tie counting half;
* **calibration**: log loss, Brier score and expected calibration error (10 bins) of the
  Bradley-Terry probability ``P(left) = sigmoid(H(left) - H(right))`` (eq. 1) on those answers;
* where the rater is an oracle of the panel (``--panel``): **agreement with its true utility**
  on the held-out pairs the oracle decides (``|u_left - u_right| > both_threshold``: it would
  not call them Both), beside ``agreement_any`` (every pair whose utilities differ at all, the
  study's held-out measure) and ``rater_agreement`` (how often the logged answers themselves
  agree with the utility on those pairs: what the answers carry).

Models (:data:`MODELS`) are :class:`hitl.preference.PreferenceModel` s: the paper's CNN, the
eigen-digit Bradley-Terry model (image only), the descriptor model (reads the oracles'
measurements: named, never a default), and two references: ``constant`` (every image alike:
0.5 everywhere) and ``utility`` (told the oracle's true utility: 1.0 agreement by construction).
Tables per model and per user, markdown and CSV.
"""
from __future__ import annotations

import fnmatch
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from hitl.config import HitlConfig
from hitl.preference import AnsweredPairs, DescriptorPreferenceLearner, PreferenceLearner, PreferenceModel
from sim.config import add_dataclass_args, resolve
from sim.errors import Parser, UserError, one_error_path
from sim.files import private_dir, write_atomic
from sim.seeding import stream_seed, torch_generator


@dataclass
class RunAnswers:
    """One run's logged answers in the order they were given."""

    run: str
    user: str
    numeral: int
    sources: tuple[str, ...]
    iteration: np.ndarray  # [n]
    left: np.ndarray  # [n, 1, 28, 28] float32, the 8-bit images shown
    right: np.ndarray
    mu: np.ndarray  # [n] 1 Left, 0 Right, 0.5 Both, nan Neither

    def __len__(self) -> int:
        return len(self.mu)


def load_answers(path, runs: str = "", users: str = "", min_answers: int = 8) -> list[RunAnswers]:
    """Every run of the log at ``path`` with at least ``min_answers`` answers (``runs``: comma-
    separated glob patterns of run names; ``users``: comma-separated names).  The log's hash
    chain is verified first: a corrupt, edited or foreign file raises ``LogError``."""
    from hitl.log import ComparisonLog

    with ComparisonLog(path, create=False) as log:
        log.verify()
        names = log.runs()
        if not names:
            raise UserError(f"{path}: the log holds no answers")
        patterns = [p for p in runs.split(",") if p]
        if patterns:
            names = [r for r in names if any(fnmatch.fnmatchcase(r, p) for p in patterns)]
            if not names:
                raise UserError(f"{path}: no run of the log matches --runs {runs!r}")
        rows = {r: log.answers(run=r) for r in names}
    wanted = [u for u in users.split(",") if u]
    if wanted:
        have = {a.user for rs in rows.values() for a in rs}
        missing = [u for u in wanted if u not in have]
        if missing:
            raise UserError(f"{path}: no answers of user(s) {', '.join(missing)} in the log; it has: "
                            f"{', '.join(sorted(have))}")
    out = []
    for r, rs in rows.items():
        rs = [a for a in rs if not wanted or a.user in wanted]
        if len(rs) < min_answers:
            continue
        out.append(RunAnswers(r, rs[0].user, int(rs[0].numeral), tuple(sorted({a.source for a in rs})),
                              np.array([a.iteration for a in rs]), np.stack([a.left for a in rs]),
                              np.stack([a.right for a in rs]),
                              np.array([np.nan if a.mu is None else a.mu for a in rs], np.float64)))
    if not out:
        raise UserError(f"{path}: no run has the {min_answers} answers a benchmark needs")
    return out


def mnist_log(path, numerals=(3, 7), panel: str = "", rounds: int = 29, K: int = 10, seed: int = 0) -> Path:
    """A log of the panel's oracles answering pairs of human writing: for each user and numeral,
    ``rounds`` rounds of K pairs of distinct MNIST digits drawn at random (the study's 290 answers
    per run, on the human distribution instead of a generator's).  Run names ``USER/NUMERAL/mnist``."""
    from hitl.feedback import Query
    from hitl.log import ComparisonLog, LoggedSource
    from oracles import load_panel
    from sim.datasets import mnist_5k
    from sim.seeding import numpy_rng

    path = Path(path)
    if path.exists():
        raise UserError(f"{path} exists: a new MNIST-pairs log needs a new file")
    data = mnist_5k()
    with ComparisonLog(path) as log:
        for user in load_panel(panel or None):
            source = LoggedSource(user, log)
            for n in numerals:
                digits, rng = data.of(int(n)), numpy_rng(seed, "mnist_log", user.name, int(n))
                for t in range(rounds):
                    pick = rng.choice(len(digits), 2 * K, replace=False)
                    source.answer_batch([Query(digits[pick[2 * k]], digits[pick[2 * k + 1]], user.name, int(n),
                                               t, f"{user.name}/{n}/mnist", k) for k in range(K)])
    return path


# -- the reference models ------------------------------------------------------------------------
class ConstantModel(AnsweredPairs):
    """Every image scores 0: P(left) = 0.5 for every pair (the floor)."""

    def __init__(self, P: int):
        self.P, self.E = P, 1
        self._init_pairs()

    def fit(self, steps=0, batch=0, gen=None, only=None) -> float:
        return float("nan")

    def member_scores(self, images: torch.Tensor) -> torch.Tensor:
        return torch.zeros(images.shape[0], 1, images.shape[1])

    def state_dict(self) -> dict:
        return {"pairs": self._pairs_state()}

    def load_state_dict(self, state: dict) -> None:
        self._load_pairs(state["pairs"])


class UtilityModel(ConstantModel):
    """Told the true utility of each run's oracle (the ceiling; it reads oracle internals)."""

    def __init__(self, users, numerals):
        super().__init__(len(users))
        self.users, self.numerals = list(users), list(numerals)

    def member_scores(self, images: torch.Tensor) -> torch.Tensor:
        x = images.numpy()
        return torch.as_tensor(np.stack([u.utility(x[p], n) for p, (u, n) in
                                         enumerate(zip(self.users, self.numerals))]))[:, None].float()


@dataclass(frozen=True)
class BenchModel:
    doc: str
    reads_oracle: bool  # it reads an oracle's measurements or utility (never a study's default)
    build: Callable  # (seeds, runs: list[RunAnswers], cfg: HitlConfig, oracles: list) -> PreferenceModel


def _eigendigits(k: int) -> BenchModel:
    def build(seeds, runs, cfg, oracles):
        from hitl.encoders import eigendigits
        return DescriptorPreferenceLearner(seeds, [r.numeral for r in runs], eigendigits(k), cfg.ensemble)
    return BenchModel(f"Bradley-Terry over [f, f^2] of the top {k} eigen-digits of MNIST (image only)", False, build)


def _autoencoder(k: int) -> BenchModel:
    def build(seeds, runs, cfg, oracles):
        from hitl.encoders import style_autoencoder
        return DescriptorPreferenceLearner(seeds, [r.numeral for r in runs], style_autoencoder(k), cfg.ensemble)
    return BenchModel(f"Bradley-Terry over [f, f^2] of a {k}-number style autoencoder's code (MNIST, augmented; "
                      "image only)", False, build)


def _descriptors(seeds, runs, cfg, oracles):
    from oracles.style import descriptors
    return DescriptorPreferenceLearner(seeds, [r.numeral for r in runs], descriptors, cfg.ensemble)


MODELS: dict[str, BenchModel] = {
    "cnn": BenchModel("the paper's CNN H (eq. 2, Adam), an ensemble as in the study",
                      False, lambda seeds, runs, cfg, oracles: PreferenceLearner.of(seeds, cfg)),
    "eigendigits": _eigendigits(8),
    "autoencoder": _autoencoder(16),
    "descriptors": BenchModel("Bradley-Terry over [f, f^2] of the oracles' style descriptors (reads them)",
                              True, _descriptors),
    "constant": BenchModel("every image alike (P = 0.5)", False,
                           lambda seeds, runs, cfg, oracles: ConstantModel(len(runs))),
    "utility": BenchModel("told the oracle's true utility (the ceiling)", True,
                          lambda seeds, runs, cfg, oracles: UtilityModel(oracles, [r.numeral for r in runs])),
}


# -- training and scoring --------------------------------------------------------------------------
def held_out(run: RunAnswers, every: int) -> np.ndarray:
    """Which answers are held out: every ``every``-th of the run (the 4th, 8th, ... for 4)."""
    return (np.arange(len(run)) % every) == every - 1


def train(model: PreferenceModel, runs: list[RunAnswers], masks: list[np.ndarray], cfg: HitlConfig,
          gen: torch.Generator) -> None:
    """Algorithm 2's rounds replayed: at each logged iteration every run's training answers of
    that round are added (Neither dropped, Algorithm 1 line 14), then H is fitted (line 16)."""
    for it in np.unique(np.concatenate([r.iteration for r in runs])):
        for p, (r, m) in enumerate(zip(runs, masks)):
            for j in np.flatnonzero((r.iteration == it) & ~m & np.isfinite(r.mu)):
                model.add(p, r.left[j], r.right[j], float(r.mu[j]))
        model.fit(cfg.h_steps, cfg.h_batch, gen)


def _agree(d_model: np.ndarray, d_true: np.ndarray) -> float:
    """Sign agreement of score gaps with true gaps (both nonzero), a tie of the model counting half."""
    return float(np.mean(np.where(d_model == 0, 0.5, np.sign(d_model) == np.sign(d_true)))) if len(d_true) else math.nan


def calibration(p_left: np.ndarray, left: np.ndarray, bins: int = 10) -> dict:
    """Log loss, Brier score and expected calibration error of ``P(left)`` against the answers."""
    if not len(p_left):
        return {"log_loss": math.nan, "brier": math.nan, "ece": math.nan}
    y = left.astype(np.float64)
    p = np.clip(p_left, 1e-6, 1 - 1e-6)
    idx = np.minimum((p_left * bins).astype(int), bins - 1)
    ece = sum(abs(p_left[idx == b].mean() - y[idx == b].mean()) * np.mean(idx == b)
              for b in range(bins) if (idx == b).any())
    return {"log_loss": float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p))),
            "brier": float(np.mean((p_left - y) ** 2)), "ece": float(ece)}


def score_runs(model: PreferenceModel, runs: list[RunAnswers], masks: list[np.ndarray], oracles: list) -> list[dict]:
    """Each run's held-out numbers (see the module docstring)."""
    m = max(int(k.sum()) for k in masks)
    images = torch.zeros(len(runs), 2 * m, 1, 28, 28)
    for p, (r, k) in enumerate(zip(runs, masks)):
        n = int(k.sum())
        images[p, :n], images[p, m:m + n] = torch.as_tensor(r.left[k]), torch.as_tensor(r.right[k])
    s = model.scores(images).double().numpy()
    rows = []
    for p, (r, k, user) in enumerate(zip(runs, masks, oracles)):
        n = int(k.sum())
        gap = s[p, :n] - s[p, m:m + n]
        mu = r.mu[k]
        dec = (mu == 0) | (mu == 1)
        row = {"run": r.run, "user": r.user, "numeral": r.numeral, "train": int((~k & np.isfinite(r.mu)).sum()),
               "held": n, "decisive": int(dec.sum()), "accuracy": _agree(gap[dec], np.where(mu[dec] == 1, 1.0, -1.0))}
        row.update(calibration(1 / (1 + np.exp(-gap[dec])), mu[dec] == 1))
        row.update(agreement=math.nan, agreement_any=math.nan, rater_agreement=math.nan, oracle_pairs=0)
        if user is not None:
            du = user.utility(r.left[k], r.numeral) - user.utility(r.right[k], r.numeral)
            clear = np.abs(du) > user.both_threshold
            row.update(agreement=_agree(gap[clear], du[clear]), agreement_any=_agree(gap[du != 0], du[du != 0]),
                       oracle_pairs=int(clear.sum()))
            answered = clear & dec
            row["rater_agreement"] = _agree(np.where(mu[answered] == 1, 1.0, -1.0), du[answered])
        rows.append(row)
    return rows


def panel_oracles(runs: list[RunAnswers], panel: str = "") -> list:
    """Each run's oracle (``None`` where its user is not in the panel or a person answered)."""
    from oracles import load_panel

    users = {u.name: u for u in load_panel(panel or None)}
    return [users.get(r.user) if r.sources == ("oracle",) else None for r in runs]


def benchmark(runs: list[RunAnswers], models: list[str], cfg: HitlConfig, oracles: list, every: int = 4,
              seed: int = 0, stack: int = 110, progress: bool = False) -> list[dict]:
    """Every model trained and scored on every run; one row per (model, run)."""
    masks = [held_out(r, every) for r in runs]
    rows = []
    for name in models:
        spec = MODELS[name]
        if name == "utility" and any(o is None for o in oracles):
            raise UserError("the utility model needs every run's rater to be an oracle of the panel")
        for lo in range(0, len(runs), stack):  # H for at most `stack` runs at once, as the study trains
            part = slice(lo, lo + stack)
            t = time.process_time()
            seeds = [stream_seed(seed, "preference_bench", r.run) for r in runs[part]]
            model = spec.build(seeds, runs[part], cfg, oracles[part])
            train(model, runs[part], masks[part], cfg, torch_generator(seed, "preference_bench", name, lo))
            got = score_runs(model, runs[part], masks[part], oracles[part])
            cpu = (time.process_time() - t) / len(got)
            rows += [{"model": name, **g, "cpu_seconds": cpu} for g in got]
            if progress:
                print(f"  {name}: runs {lo + 1}-{lo + len(got)} of {len(runs)} in {cpu * len(got):.1f} CPU s",
                      flush=True)
    return rows


# -- tables ----------------------------------------------------------------------------------------
COLUMNS = ("accuracy", "log_loss", "ece", "agreement", "agreement_any", "rater_agreement")


def _mean(xs) -> float:
    xs = [x for x in xs if x == x]
    return float(np.mean(xs)) if xs else math.nan


def summary(rows: list[dict]) -> dict:
    """Per model: the mean of each column over runs, and per user the mean agreement."""
    out = {}
    for name in dict.fromkeys(r["model"] for r in rows):
        mine = [r for r in rows if r["model"] == name]
        by_user = {u: _mean(r["agreement"] for r in mine if r["user"] == u)
                   for u in dict.fromkeys(r["user"] for r in mine)}
        agreements = [v for v in by_user.values() if v == v]
        out[name] = {**{c: _mean(r[c] for r in mine) for c in COLUMNS}, "runs": len(mine),
                     "min_user_agreement": min(agreements) if agreements else math.nan, "by_user": by_user,
                     "cpu_seconds_per_run": _mean(r["cpu_seconds"] for r in mine)}
    return out


def _f(x) -> str:
    return "-" if x != x else f"{x:.3f}"


def markdown(summ: dict, log: str, every: int) -> str:
    lines = [f"# Offline preference benchmark: {log}", "",
             f"Every {every}th answer of each run held out; each model trained on the rest round by round "
             "(Algorithm 2's replay).  accuracy: held-out Left/Right answers; agreement: the oracle's true "
             "utility on held-out pairs it decides (|gap| > its Both threshold); agreement_any: every pair "
             "whose utilities differ; rater: the logged answers' own agreement with the utility.", "",
             "| model | runs | accuracy | log loss | ECE | agreement | agreement_any | rater | min user agreement | "
             "CPU s / run |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in summ.items():
        lines.append(f"| {name} | {s['runs']} | {_f(s['accuracy'])} | {_f(s['log_loss'])} | {_f(s['ece'])} | "
                     f"{_f(s['agreement'])} | {_f(s['agreement_any'])} | {_f(s['rater_agreement'])} | "
                     f"{_f(s['min_user_agreement'])} | {s['cpu_seconds_per_run']:.2f} |")
    users = list(dict.fromkeys(u for s in summ.values() for u in s["by_user"]))
    lines += ["", "Agreement with the true utility per user (mean over the user's runs):", "",
              "| model | " + " | ".join(users) + " |", "|---|" + "---|" * len(users)]
    for name, s in summ.items():
        lines.append(f"| {name} | " + " | ".join(_f(s["by_user"].get(u, math.nan)) for u in users) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = Parser(prog="python -m studies.preference_bench",
                description="Compare preference models on the answers of a comparison log.")
    ap.add_argument("--log", required=True, help="a comparison log (comparisons.sqlite)")
    ap.add_argument("--make-mnist-log", default="", metavar="NUMERALS",
                    help="first write LOG (a new file): the panel's oracles answering 290 random pairs of MNIST "
                         "digits per user and numeral, e.g. 3,7")
    ap.add_argument("--models", default="cnn,eigendigits,descriptors,constant,utility",
                    help=f"comma-separated, from: {', '.join(MODELS)}")
    ap.add_argument("--runs", default="", help="comma-separated glob patterns of run names (default: all)")
    ap.add_argument("--users", default="", help="comma-separated users (default: all)")
    ap.add_argument("--panel", default="", help="the panel file whose oracles answered (default: the default ten)")
    ap.add_argument("--holdout-every", type=int, default=4, help="hold out every n-th answer of a run")
    ap.add_argument("--seed", type=int, default=0, help="seed of the held-out split and the models (default 0)")
    ap.add_argument("--out", default="", help="folder for preference_bench.md / .csv / .json")
    ap.add_argument("--config", default="", help="a TOML/JSON file with a [hitl] table (H's training settings)")
    add_dataclass_args(ap.add_argument_group("H's training (HitlConfig: h_steps, h_batch, ensemble, lr_H, "
                                             "h_weight_decay, h_shift)"), HitlConfig, prefix="hitl-")
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        models = [m for m in args.models.split(",") if m]
        bad = [m for m in models if m not in MODELS]
        if bad or not models:
            raise UserError(f"unknown model(s) {', '.join(bad) or '(none given)'}; known: {', '.join(MODELS)}")
        if args.holdout_every < 2:
            raise UserError(f"--holdout-every must be at least 2; got {args.holdout_every}")
        cfg = resolve(HitlConfig, args, section="hitl", prefix="hitl-")
        if args.make_mnist_log:
            try:
                numerals = [int(n) for n in args.make_mnist_log.split(",")]
            except ValueError:
                raise UserError(f"--make-mnist-log takes comma-separated numerals; "
                                f"got {args.make_mnist_log!r}") from None
            if not numerals or any(not 0 <= n <= 9 for n in numerals):
                raise UserError(f"--make-mnist-log takes numerals 0-9; got {args.make_mnist_log!r}")
            mnist_log(args.log, numerals, args.panel, seed=args.seed)
        runs = load_answers(args.log, args.runs, args.users, min_answers=2 * args.holdout_every)
        oracles = panel_oracles(runs, args.panel)
        torch.set_num_threads(1)
        rows = benchmark(runs, models, cfg, oracles, args.holdout_every, args.seed, progress=True)
        summ = summary(rows)
        md = markdown(summ, args.log, args.holdout_every)
        print(md)
        if args.out:
            out = Path(args.out)
            private_dir(out)
            write_atomic(out / "preference_bench.md", md.encode())
            header = list(rows[0])
            write_atomic(out / "preference_bench.csv", (",".join(header) + "\n" + "".join(
                ",".join(str(r[h]) for h in header) + "\n" for r in rows)).encode())
            write_atomic(out / "preference_bench.json", json.dumps({"summary": summ, "rows": rows}, indent=1).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Measuring the study: the groups' writing read back, and every number of the report computed
from it (:func:`evaluate` -> :class:`Evaluation`), plus the query-efficiency experiment."""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hitl.config import HitlConfig
from hitl.runs import NOPREF, RunSpec, run_name
from sim.errors import UserError
from sim.progress import NoPhase, Phase
from studies.ten_users.config import StudyConfig
from studies.ten_users.plan import RESULT
from studies.ten_users.train import preference_model

GRADES = ("Poor", "Fair", "Good")
D_ONLY = ""  # the discriminator-only framework's user: run_name(D_ONLY, d, s) is "nopref/d/s"


def empty_meta() -> dict:
    """The groups' metadata that ``evaluate`` and the report read, before any group is added:
    per run H's three agreement measures and its answer count, per group its curves, seconds,
    CPU seconds (by part and in all) and peak memory."""
    return {"h_accuracy": {}, "h_accuracy_decided": {}, "h_accuracy_human": {}, "curves": [], "answers": {},
            "seconds": [], "cpu_seconds": [], "group_cpu_seconds": [], "peak_rss_bytes": []}


def _group_result(d: Path) -> tuple[dict, np.ndarray]:
    """A trained group's ``result.json`` and its final writing ``[runs, n, 28, 28]`` in [0, 1],
    or a :class:`UserError` naming the file that is not what the group wrote."""
    fix = f"remove {d / RESULT} and {d / 'result.npz'} to train the group again"
    try:
        info = json.loads((d / RESULT).read_text())
        runs = info["runs"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{d / RESULT}: not a trained group's result ({type(exc).__name__}); {fix}") from None
    try:
        with np.load(d / "result.npz") as z:
            arr = z["images"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(f"{d / 'result.npz'}: not a trained group's writing ({type(exc).__name__}); {fix}") from None
    if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[0] != len(runs) or arr.shape[2:] != (28, 28):
        raise UserError(f"{d / 'result.npz'}: holds images {arr.shape} of {arr.dtype}, not {len(runs)} runs' "
                        f"28x28 writing; {fix}")
    return info, arr.astype(np.float32) / 255


def load_results(dirs: list[Path]) -> tuple[dict[str, np.ndarray], dict]:
    """Each run's final writing ``{run: [n, 1, 28, 28]}`` and the groups' metadata."""
    images, meta = {}, empty_meta()
    for d in dirs:
        info, arr = _group_result(Path(d))
        for r, name in enumerate(info["runs"]):
            images[name] = arr[r][:, None]
        meta["h_accuracy"].update(info["h_accuracy"])
        for key in ("h_accuracy_decided", "h_accuracy_human"):  # absent from older groups' results
            meta[key].update(info.get(key, {}))
        meta["answers"].update(info["answers"])
        meta["curves"].append(info["curves"])
        meta["seconds"].append(info["seconds"])
        meta["cpu_seconds"].append(info.get("cpu_seconds_by_part", {}))
        meta["group_cpu_seconds"].append(info.get("cpu_seconds", 0.0))  # the group process's, all of it
        meta["peak_rss_bytes"].append(info.get("peak_rss_bytes", 0))
    return images, meta


def query_efficiency(study: StudyConfig, cfg: HitlConfig, users, pools: dict, phase: Phase | None = None) -> dict:
    """H's held-out accuracy against the number of answers, random against active selection.

    For each (user, numeral): a pool of the discriminator-only model's final writing, split
    into a query half and a held-out half; each round (``hitl.preference_round``, as in
    Algorithm 2) shows K pairs chosen from N images of the query half (at random, or by the
    disagreement of a 3-member ensemble), trains H (``h_steps`` on all answers) and scores it on
    held-out pairs the oracle decides."""
    import torch

    from hitl.preference import PreferenceLearner
    from hitl.preference_round import Asker, PreferenceRound
    from sim.seeding import numpy_rng, stream_seed, torch_generator

    cases = [(u, n) for u in users for n in pools]
    if not cases:
        return {}
    curves = {}
    for mode in ("random", "active"):
        seeds = [stream_seed(study.seed, u.name, n) for u, n in cases]
        factory = preference_model(study.h_model, 3)
        learner = (PreferenceLearner.of(seeds, cfg, ensemble=3) if factory is None
                   else factory(seeds, [RunSpec(f"efficiency/{u.name}/{n}", n, u.name) for u, n in cases]))
        askers = [Asker(f"efficiency/{mode}/{u.name}/{n}", u.name, n) for u, n in cases]
        round_ = PreferenceRound(learner, {u.name: u for u in users}, askers, cfg.K, mode, cfg.h_steps, cfg.h_batch)
        test = []
        for u, n in cases:
            x = pools[n]
            half = len(x) // 2
            a, b = np.arange(half, len(x) - 1, 2), np.arange(half + 1, len(x), 2)
            ut = u.utility(x, n)
            dec = ut[a] != ut[b]
            test.append((x[a][dec], x[b][dec], (ut[a] > ut[b])[dec]))
        acc = np.zeros((len(cases), study.efficiency_rounds))
        for t in range(study.efficiency_rounds):
            rngs = [numpy_rng(study.seed, mode, u.name, n, t) for u, n in cases]
            shown = torch.stack([torch.as_tensor(pools[n][rng.choice(len(pools[n]) // 2, cfg.N, replace=False)])
                                 for (_, n), rng in zip(cases, rngs)])
            round_(t, shown, rngs, torch_generator(study.seed, mode, t))
            if phase is not None:
                phase.advance()
            acc[:, t] = learner.accuracies(test)  # every case's held-out pairs in one call of the stacked H
        curves[mode] = acc
    return {"answers": [(t + 1) * cfg.K for t in range(study.efficiency_rounds)],
            "random": curves["random"].mean(0).tolist(), "active": curves["active"].mean(0).tolist(),
            "cases": [f"{u.name}/{n}" for u, n in cases]}


@dataclass
class Evaluation:
    """Every number of the report (see ``studies.ten_users.report``)."""

    names: list[str]  # the users
    nums: list[int]
    seeds: list[int]
    n: int  # samples per set
    t3: dict  # (user or NOPREF, numeral) -> FID against MNIST, mean over seeds
    t3_headers: list[str]
    t3_rows: list[list]
    kid_rows: list[list]
    nopref_best: int  # numerals where the discriminator-only model has the smallest FID
    inter_user: np.ndarray  # [users, users]: mean FID between users (diagonal: between seeds)
    perm: dict  # the permutation test of the inter / intra ratio
    inter_mean: float
    intra_mean: float
    per_numeral: list[list]  # [numeral, inter, intra, ratio]
    win_nopref: dict  # user -> own-model win rate against the discriminator-only model
    win_matrix: np.ndarray  # [judge, other user]
    grades: dict  # user -> survey grade
    survey_counts: dict
    h_acc: dict  # user -> H's held-out agreement with the true utility
    efficiency: dict = field(default_factory=dict)
    # the rulers, per run (user or NOPREF, numeral, seed): the fraction of its samples an
    # independent reader (studies.reader) reads as its numeral, and its variety (mean pairwise
    # distance in the FID features) over the discriminator-only run's of the same numeral and seed
    readability: dict = field(default_factory=dict)
    variety: dict = field(default_factory=dict)
    reader_ceiling: dict = field(default_factory=dict)  # numeral -> the reader's recall on held-out MNIST digits
    nopref_variety_vs_mnist: dict = field(default_factory=dict)  # numeral -> D-only variety / MNIST's, mean over seeds
    # how far each user's model moved from the D-only one: FID between a run's writing and the
    # D-only run's of the same numeral and seed, mean over numerals and seeds; beside it the
    # D-only model's own seed-to-seed FID (how far two D-only runs lie apart)
    to_nopref: dict = field(default_factory=dict)
    nopref_seed_fid: float = float("nan")
    h_acc_decided: dict = field(default_factory=dict)  # user -> H's agreement on the held-out pairs the user decides
    h_acc_human: dict = field(default_factory=dict)  # user -> the same on pairs of human digits (MNIST)

    def per_user(self, what: dict, reduce=np.mean) -> dict:
        """``reduce`` of a per-run ruler over each user's runs (numerals and seeds); NOPREF too."""
        return {u: float(reduce([v for (w, _, _), v in what.items() if w == u])) for u in self.names + [NOPREF]
                if any(w == u for (w, _, _) in what)}

    @property
    def divergence_ratio(self) -> float:
        return self.inter_mean / self.intra_mean if self.intra_mean and np.isfinite(self.intra_mean) else float("nan")


def evaluation_steps(study: StudyConfig, images: dict) -> int:
    """Steps of :func:`evaluate` for its phase's progress: a set's features, then per numeral
    MNIST's features, the rulers (readability and variety, one step), per numeral its KID, its
    divergence and its win rates, the permutation test, and the query-efficiency rounds (random
    and active)."""
    nums = len(study.numeral_list())
    eff = 2 * study.efficiency_rounds if study.efficiency_users > 0 and study.efficiency_numerals > 0 else 0
    return len(images) + nums + 1 + 3 * nums + 1 + eff


def evaluate(study: StudyConfig, cfg: HitlConfig, users, images: dict, meta: dict,
             phase: Phase | None = None) -> Evaluation:
    """Every number of the report from the runs' final writing; ``phase`` shows how far it is
    (:func:`evaluation_steps` steps) and changes nothing."""
    phase = phase or NoPhase()
    from oracles import survey
    from sim.datasets import load_digits
    from studies.divergence import fid_matrix, permutation_test, ratio
    from studies.metrics import FeatureExtractor, feature_stats, frechet_distance, kid, variety
    from studies.reader import KnnReader, heldout_recall

    data = load_digits()
    phase.stage("the FID features (digit classifier)")
    fx = FeatureExtractor.for_digits(data=data, progress=study.progress and phase.mode == "bar")
    nums, seeds, names = study.numeral_list(), study.seed_list(), [u.name for u in users]
    n = study.samples
    feats = {}
    for k, v in images.items():
        feats[k] = fx(v[:n])
        phase.advance()
    rng = np.random.default_rng(study.seed)
    mnist_feats = {}
    for d in nums:
        real = data.of(d)
        if len(real) < n:
            raise ValueError(f"only {len(real)} MNIST images of {d}; samples must be <= that for equal counts")
        mnist_feats[d] = fx(real[rng.choice(len(real), n, replace=False)])
        phase.advance()
    mnist_stats = {d: feature_stats(f) for d, f in mnist_feats.items()}
    stats = {k: feature_stats(f) for k, f in feats.items()}  # each run's mean and covariance

    # the rulers: readability by an independent reader, variety against the D-only run
    phase.stage("readability (kNN reader) and variety")
    reader, ceiling = KnnReader.for_digits(data), heldout_recall(data=data)
    readability, variety_of = {}, {}
    for u in names + [D_ONLY]:
        for d in nums:
            for s in seeds:
                run = run_name(u, d, s)
                readability[(u or NOPREF, d, s)] = reader.readability(images[run][:n], d)
                variety_of[(u or NOPREF, d, s)] = variety(feats[run], feats[run_name(D_ONLY, d, s)])
    phase.advance()
    ceiling = {d: ceiling[d] for d in nums}
    to_nopref = {u: float(np.mean([frechet_distance(*stats[run_name(u, d, s)], *stats[run_name(D_ONLY, d, s)])
                                   for d in nums for s in seeds])) for u in names}
    seed_pairs = [(a, b) for i, a in enumerate(seeds) for b in seeds[i + 1:]]
    nopref_seed_fid = float(np.mean([frechet_distance(*stats[run_name(D_ONLY, d, a)], *stats[run_name(D_ONLY, d, b)])
                                     for d in nums for a, b in seed_pairs])) if seed_pairs else float("nan")
    nopref_vs_mnist = {d: float(np.mean([variety(feats[run_name(D_ONLY, d, s)], mnist_feats[d]) for s in seeds]))
                       for d in nums}

    def fid_mnist(user, d, s):
        return frechet_distance(*stats[run_name(user, d, s)], *mnist_stats[d])

    # Table 3: FID against MNIST, mean over seeds
    phase.stage("Table 3: FID and KID against MNIST")
    t3_rows, t3 = [], {}
    for d in nums:
        row = [d]
        for u in names + [D_ONLY]:
            t3[(u or NOPREF, d)] = float(np.mean([fid_mnist(u, d, s) for s in seeds]))
            row.append(t3[(u or NOPREF, d)])
        t3_rows.append(row)
    t3_headers = ["Digit", *names, "Without Preference Network"]
    nopref_best = sum(1 for d in nums if t3[(NOPREF, d)] <= min(t3[(u, d)] for u in names))
    kid_rows = []
    for d in nums:
        kid_rows.append([d] + [float(np.mean([kid(feats[run_name(u, d, s)], mnist_feats[d], seed=study.seed)
                                              for s in seeds])) for u in names + [D_ONLY]])
        phase.advance()

    # divergence: sets (user, seed) per numeral
    labels = np.array([i for i, _ in enumerate(names) for _ in seeds])
    mats, inter_user = [], np.zeros((len(names), len(names)))
    phase.stage("divergence: FID between every two users' writing")
    for d in nums:
        phase.advance()
        m = fid_matrix([feats[run_name(u, d, s)] for u in names for s in seeds])
        mats.append(m)
        k = len(seeds)
        for i in range(len(names)):
            for j in range(len(names)):
                block = m[i * k:(i + 1) * k, j * k:(j + 1) * k]
                if i == j:  # two seeds of the same user; with one seed there is no intra-user noise
                    inter_user[i, j] += (block[~np.eye(k, dtype=bool)].mean() if k > 1 else np.nan) / len(nums)
                else:
                    inter_user[i, j] += block.mean() / len(nums)
    phase.stage(f"the permutation test ({study.permutations} permutations)")
    perm = (permutation_test(mats, labels, study.permutations, seed=study.seed)
            if len(seeds) > 1 and len(names) > 1 else {})
    phase.advance()
    off = ~np.eye(len(names), dtype=bool)
    inter_mean = float(inter_user[off].mean()) if len(names) > 1 else float("nan")
    intra_mean = float(np.diag(inter_user).mean()) if len(seeds) > 1 else float("nan")

    # win rates judged by each oracle; survey.  Numeral-major, so that the oracles' perception
    # cache measures each set of writing once for all ten judges.
    wins = np.full((len(names), len(names), len(nums)), 0.5)
    w_nopref = np.zeros((len(names), len(nums)))
    g_idx = np.zeros((len(names), len(nums)), int)
    phase.stage("win rates and the survey (every oracle judges)")
    # (Judging the numerals in two processes measured no faster on the 2-core machine, 154 s
    # against 151 s of wall time for the default study: this process keeps both cores busy.)
    for t, d in enumerate(nums):
        phase.advance()
        sets = {v: np.concatenate([images[run_name(v, d, s)] for s in seeds]) for v in names + [D_ONLY]}
        for i, u in enumerate(users):
            w_nopref[i, t] = u.win_rate(sets[u.name], sets[D_ONLY], d)
            g_idx[i, t] = GRADES.index(survey(u, sets[u.name], sets[D_ONLY], d))
            for j, v in enumerate(names):
                if i != j:
                    wins[i, j, t] = u.win_rate(sets[u.name], sets[v], d)
    # NaN: no decisive comparison for a numeral
    win_nopref = {u: float(np.nanmean(w_nopref[i])) for i, u in enumerate(names)}
    grades = {u: GRADES[int(np.median(g_idx[i]))] for i, u in enumerate(names)}
    win_matrix = np.nanmean(wins, 2)  # NaN: no decisive comparison for that numeral
    runs_of = {u: [run_name(u, d, s) for d in nums for s in seeds] for u in names}
    h_acc, h_decided, h_human = ({u: float(np.mean([m[r] for r in runs_of[u] if r in m] or [np.nan])) for u in names}
                                 for m in (meta["h_accuracy"], meta["h_accuracy_decided"], meta["h_accuracy_human"]))

    # query efficiency on the discriminator-only model's writing
    eff = {}
    if study.efficiency_users > 0:
        pools = {d: images[run_name(D_ONLY, d, seeds[0])] for d in nums[:study.efficiency_numerals]}
        phase.stage("query efficiency: random against active pairs")
        eff = query_efficiency(study, cfg, users[:study.efficiency_users], pools, phase)

    survey_counts = {g: sum(1 for v in grades.values() if v == g) for g in GRADES}
    per_numeral = [[d, *ratio(m, labels)] for d, m in zip(nums, mats)]  # one seed: intra and ratio NaN
    return Evaluation(names, nums, seeds, n, t3, t3_headers, t3_rows, kid_rows, nopref_best, inter_user,
                      perm, inter_mean, intra_mean, per_numeral, win_nopref, win_matrix, grades, survey_counts, h_acc,
                      eff,
                      readability, variety_of, ceiling, nopref_vs_mnist, to_nopref, nopref_seed_fid, h_decided, h_human)

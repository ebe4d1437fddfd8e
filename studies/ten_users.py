"""``python -m studies.ten_users``: the ten-user experiment of paper 000 (section IV).

Ten oracle users x ten numerals with the preference network, plus the framework without it
(discriminator only), at the paper's scale (``T=800, H=500, S=10, K=10, N=64``; 290 answers per
user and numeral), with a second training seed per run to measure the noise of training itself.
The report (markdown, CSV, PNG) in the output folder holds:

* Table 3: FID of each user's writing against MNIST per numeral, with the without-preference
  column and the smallest of each row in bold; Table 2: the satisfaction survey;
* divergence: FID between users' writing (10x10 per numeral and averaged) against the FID
  between two seeds of one user, with a permutation test;
* each oracle's win rate for its own model against the without-preference model and against
  the other users' models; H's accuracy on held-out comparisons per user;
* sample grids like Fig. 6, learning curves, and query efficiency (H's accuracy against the
  number of answers, random against active pair selection).

Training runs in ``workers`` processes, each a stack of runs trained in lockstep; every process
checkpoints and every answer is in ``comparisons.sqlite``, so an interrupted study continues
where it stopped when started again with the same options.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from hitl.config import HitlConfig
from sim.config import ConfigError, add_dataclass_args, resolve
from hitl.train import RunSpec

GRADES = ("Poor", "Fair", "Good")
H_MODELS = ("cnn", "descriptors")


@dataclass
class StudyConfig:
    panel: str = ""  # panel file (TOML/JSON); "" = the default ten users
    users: str = ""  # comma-separated names from the panel; "" = all of them
    numerals: str = "0,1,2,3,4,5,6,7,8,9"
    seeds: str = "0,1"  # training seeds per run: two give the intra-user noise
    writer: str = "fast"  # "fast" or "arm"
    scale: float = 1.0  # fraction of the paper's T and H (1.0: T=800, H=500)
    samples: int = 500  # final samples per run for FID (= MNIST images per numeral)
    groups: int = 2  # runs are trained in this many stacks (it fixes the numbers: keep it to compare)
    workers: int = 2  # processes training the groups (does not change the numbers)
    out: str = "runs/ten_users"
    efficiency_users: int = 3  # users in the query-efficiency experiment (0: skip it)
    efficiency_numerals: int = 2
    efficiency_rounds: int = 30  # rounds of K pairs: 30 x 10 = 300 answers
    permutations: int = 10000
    human: str = ""  # comma-separated users answered by a person at the terminal (in-process)
    ray: str = ""  # "local" or a Ray address: fan the training groups out as Ray tasks
    arm_workers: int = 0  # with --writer arm and --ray: arm workers feeding each group through
    #                       TorchRL's RayCollector (the learner stays in this process)
    seed: int = 0  # seed of evaluation sampling and the permutation test
    reward: str = "learned"  # r^HP from H ("learned") or, an upper-bound ablation, the oracle
    #                          users' true utilities ("oracle"; H still learns from the answers)
    h_model: str = "cnn"  # H: the paper's CNN ("cnn") or a Bradley-Terry model linear in style
    #                       descriptors ("descriptors", oracles.style.descriptors; ours)
    progress: bool = True

    def __post_init__(self):
        if self.workers < 1 or self.groups < 1:
            raise ConfigError(f"workers and groups must be >= 1; got {self.workers}, {self.groups}")
        if not 0 < self.scale <= 1.0:
            raise ConfigError(f"scale must lie in (0, 1]; got {self.scale}")
        if self.arm_workers < 0:
            raise ConfigError(f"arm_workers must be >= 0; got {self.arm_workers}")
        if self.arm_workers and (self.writer != "arm" or not self.ray):
            raise ConfigError("arm_workers needs --writer arm and --ray (local or a cluster address)")
        if self.reward not in ("learned", "oracle"):
            raise ConfigError(f"reward must be 'learned' or 'oracle'; got {self.reward!r}")
        if self.h_model not in H_MODELS:
            raise ConfigError(f"h_model must be one of {', '.join(H_MODELS)}; got {self.h_model!r}")
        if self.reward == "oracle" and self.human:
            raise ConfigError("reward 'oracle' rewards G with the oracle users' true utilities; "
                              f"a person ({self.human}) has none to read")
        if self.samples < 16:
            raise ConfigError(f"samples must be >= 16; got {self.samples}")
        self.numeral_list()
        self.seed_list()

    def numeral_list(self) -> list[int]:
        try:
            nums = [int(x) for x in str(self.numerals).replace(" ", "").split(",") if x != ""]
        except ValueError:
            raise ConfigError(f"numerals must be comma-separated integers 0-9; got {self.numerals!r}") from None
        if not nums or any(not 0 <= n <= 9 for n in nums) or len(set(nums)) != len(nums):
            raise ConfigError(f"numerals must be distinct integers 0-9; got {self.numerals!r}")
        return nums

    def seed_list(self) -> list[int]:
        try:
            seeds = [int(x) for x in str(self.seeds).replace(" ", "").split(",") if x != ""]
        except ValueError:
            raise ConfigError(f"seeds must be comma-separated integers; got {self.seeds!r}") from None
        if not seeds or len(set(seeds)) != len(seeds):
            raise ConfigError(f"seeds must be distinct integers; got {self.seeds!r}")
        return seeds


def hitl_config(study: StudyConfig, base: HitlConfig) -> HitlConfig:
    """The paper's T and H scaled by ``study.scale`` (S, K, N unchanged)."""
    if study.scale == 1.0:
        return replace(base, writer=study.writer)
    T = max(int(round(base.T * study.scale)), 2)
    H = min(int(round(base.H * study.scale)), T - 1)
    return replace(base, T=T, H=H, writer=study.writer)


def plan_runs(study: StudyConfig, users: list[str]) -> list[RunSpec]:
    runs = []
    for s in study.seed_list():
        for n in study.numeral_list():
            runs.append(RunSpec(f"nopref/{n}/s{s}", n, user="", preference=False, seed=s))
            runs += [RunSpec(f"{u}/{n}/s{s}", n, user=u, preference=True, seed=s) for u in users]
    return runs


def split_groups(runs: list[RunSpec], k: int) -> list[list[RunSpec]]:
    """Round-robin into k groups (balanced work per process); deterministic."""
    groups = [runs[i::k] for i in range(k)]
    return [g for g in groups if g]


# -- training (one process per group) ---------------------------------------------------------
def true_utility_reward(specs: list[RunSpec], panel: dict):
    """The upper-bound ablation's r^HP: each preference run's images scored by its oracle
    user's true utility (what a perfect H would learn), ``[P, n]``."""
    pref = [s for s in specs if s.preference]
    missing = sorted({s.user for s in pref if not hasattr(panel.get(s.user), "utility")})
    if missing:
        raise ConfigError(f"reward 'oracle' needs oracle users; no utility for: {', '.join(missing)}")

    def reward(images):
        import torch

        return torch.stack([torch.as_tensor(panel[s.user].utility(images[p].numpy(), s.numeral), dtype=torch.float32)
                            for p, s in enumerate(pref)])
    return reward


def preference_model(h_model: str, ensemble: int):
    """The factory Algorithm 2 builds H with (``None``: the paper's CNN).  ``descriptors``: a
    Bradley-Terry model linear in ``[f, f^2]`` of the style descriptors ``f`` (z units of the
    numeral's MNIST digits), the realizable case where H reads what the oracles measure but
    must learn from the answers which way and how much each user cares."""
    if h_model == "cnn":
        return None
    if h_model != "descriptors":
        raise ConfigError(f"h_model must be one of {', '.join(H_MODELS)}; got {h_model!r}")
    from hitl.preference import DescriptorPreferenceLearner
    from oracles.style import descriptors

    def make(seeds, specs):
        return DescriptorPreferenceLearner(seeds, [s.numeral for s in specs], descriptors, ensemble)
    return make


def train_group(job: dict) -> str:
    """Train one group of runs and write its evaluation artefacts; returns the group folder."""
    import torch

    torch.set_num_threads(1)
    from hitl.log import ComparisonLog
    from hitl.train import Algorithm2
    from oracles import load_panel

    gdir = Path(job["dir"])
    done = gdir / "result.json"
    if done.exists():
        return str(gdir)
    t0 = time.time()
    specs = [RunSpec(**s) for s in job["specs"]]
    cfg = HitlConfig(**job["hitl"])
    panel = {u.name: u for u in load_panel(job["panel"] or None)}
    sources = dict(panel)
    for name in job.get("human", []):
        from hitl.ask import TerminalSource  # a person at this terminal instead of the oracle

        mine = [s.run for s in specs if s.preference and s.user == name]  # progress: answer 37 of 290
        sources[name] = TerminalSource(name, total=cfg.queries_per_run * len(mine), runs=mine)
    log = ComparisonLog(job["log"])
    users = {u: sources[u] for u in {s.user for s in specs if s.preference}}
    bar = job["position"] if job["progress"] else False
    reward_model = true_utility_reward(specs, panel) if job.get("reward") == "oracle" else None
    h_factory = preference_model(job.get("h_model", "cnn"), cfg.ensemble)
    if job.get("arm_workers"):  # arm workers anywhere in the Ray cluster feed this learner
        from hitl.distributed import RayArmAlgorithm2

        algo = RayArmAlgorithm2(specs, users, cfg, log=log, out_dir=gdir, progress=bar, address=job["ray"],
                                num_workers=job["arm_workers"], reward_model=reward_model,
                                preference_model=h_factory)
    else:
        algo = Algorithm2(specs, users, cfg, log=log, out_dir=gdir, progress=bar, reward_model=reward_model,
                          preference_model=h_factory)
    algo.train()
    images, _ = algo.sample(job["samples"], seed=job["seed"])
    held, _ = algo.sample(400, seed=job["seed"] + 7919)  # held-out writing for H's accuracy
    h_acc = {}
    if algo.pref is not None:
        for p, r in enumerate(algo.pref_idx):
            spec = specs[r]
            user = panel[spec.user] if spec.user in panel else None
            if user is None:
                continue
            x = held[r].numpy()
            u = user.utility(x, spec.numeral)
            a, b = np.arange(0, len(x), 2), np.arange(1, len(x), 2)
            decisive = u[a] != u[b]
            if decisive.any():
                h_acc[spec.run] = algo.pref.accuracy(p, x[a][decisive], x[b][decisive], (u[a] > u[b])[decisive])
    np.savez_compressed(gdir / "result.npz", images=np.round(images.numpy()[:, :, 0] * 255).astype(np.uint8))
    curves = {
        "d_real": [h["d_real"] for h in algo.history], "d_fake": [h["d_fake"] for h in algo.history],
        "h_accuracy": [(h["iteration"], h["h_accuracy"]) for h in algo.history if "h_accuracy" in h],
    }
    json.dump({"runs": [s.run for s in specs], "h_accuracy": h_acc, "curves": curves,
               "answers": {s.run: log.count(s.run) for s in specs if s.preference},
               "seconds": time.time() - t0}, open(gdir / ".result.tmp", "w"))
    os.replace(gdir / ".result.tmp", done)
    algo.close()
    log.close()
    return str(gdir)


def run_training(study: StudyConfig, cfg: HitlConfig, runs: list[RunSpec], out: Path) -> list[Path]:
    groups = split_groups(runs, study.groups)
    human = [h for h in study.human.split(",") if h]
    jobs = [dict(dir=str(out / "work" / f"group{k}"), specs=[asdict(s) for s in g], hitl=asdict(cfg),
                 panel=study.panel, log=str(out / "comparisons.sqlite"), samples=study.samples,
                 seed=study.seed, progress=study.progress, position=k % study.workers, human=human,
                 arm_workers=study.arm_workers, ray=study.ray, reward=study.reward, h_model=study.h_model)
            for k, g in enumerate(groups)]
    if study.arm_workers:  # the learners run here, one group after another; the arms run on Ray
        return [Path(train_group(j)) for j in jobs]
    if human:  # a person answers at this terminal: everything runs in this process, in order
        return [Path(train_group(j)) for j in jobs]
    if study.ray:
        from studies.scale_out import run_jobs_on_ray

        return [Path(p) for p in run_jobs_on_ray(train_group, jobs, study.ray)]
    if len(jobs) == 1 or study.workers == 1:
        return [Path(train_group(j)) for j in jobs]
    with ProcessPoolExecutor(min(len(jobs), study.workers), mp_context=get_context("spawn")) as pool:
        return [Path(p) for p in pool.map(train_group, jobs)]


# -- evaluation ---------------------------------------------------------------------------------
def load_results(dirs: list[Path]) -> tuple[dict[str, np.ndarray], dict]:
    images, meta = {}, {"h_accuracy": {}, "curves": [], "answers": {}, "seconds": []}
    for d in dirs:
        info = json.load(open(d / "result.json"))
        arr = np.load(d / "result.npz")["images"].astype(np.float32) / 255
        for r, name in enumerate(info["runs"]):
            images[name] = arr[r][:, None]
        meta["h_accuracy"].update(info["h_accuracy"])
        meta["answers"].update(info["answers"])
        meta["curves"].append(info["curves"])
        meta["seconds"].append(info["seconds"])
    return images, meta


def query_efficiency(study: StudyConfig, cfg: HitlConfig, users, pools: dict, out: Path) -> dict:
    """H's held-out accuracy against the number of answers, random against active selection.

    For each (user, numeral): a pool of the discriminator-only model's final writing, split
    into a query half and a held-out half; each round shows K pairs chosen from N images of the
    query half (at random, or by the disagreement of a 3-member ensemble), trains H
    (``h_steps`` on all answers) and scores it on held-out pairs the oracle decides."""
    import torch

    from hitl.feedback import Query, answer_all
    from sim.seeding import stream_seed
    from hitl.preference import PreferenceLearner
    from hitl.selection import active_pairs, random_pairs

    cases = [(u, n) for u in users for n in pools]
    if not cases:
        return {}
    curves = {}
    for mode in ("random", "active"):
        seeds = [stream_seed(study.seed, u.name, n) for u, n in cases]
        factory = preference_model(study.h_model, 3)
        learner = (PreferenceLearner(seeds, ensemble=3, lr=cfg.lr_H) if factory is None
                   else factory(seeds, [RunSpec(f"efficiency/{u.name}/{n}", n, u.name) for u, n in cases]))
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
            per_user: dict[str, list] = {}
            for p, (u, n) in enumerate(cases):
                rng = np.random.default_rng(stream_seed(study.seed, mode, u.name, n, t))
                idx = rng.choice(len(pools[n]) // 2, cfg.N, replace=False)
                imgs = torch.as_tensor(pools[n][idx])
                if mode == "active":
                    h = learner.member_scores(torch.zeros(len(cases), cfg.N, 1, 28, 28).index_copy_(
                        0, torch.tensor([p]), imgs[None]))[p]
                    pairs = active_pairs(h, cfg.K, rng)
                else:
                    pairs = random_pairs(cfg.N, cfg.K, rng)
                qs = [Query(imgs[i].numpy(), imgs[j].numpy(), u.name, n, t, f"efficiency/{mode}/{u.name}/{n}", k)
                      for k, (i, j) in enumerate(pairs)]
                per_user.setdefault(u.name, []).append((p, u, qs))
            for name, items in per_user.items():
                src = items[0][1]
                flat = [q for _, _, qs in items for q in qs]
                ans = iter(answer_all(src, flat))
                for p, _, qs in items:
                    for q in qs:
                        a = next(ans)
                        if a.mu is not None:
                            learner.add(p, q.left, q.right, a.mu)
            learner.fit(cfg.h_steps, cfg.h_batch, torch.Generator().manual_seed(stream_seed(study.seed, mode, t)))
            for p in range(len(cases)):
                acc[p, t] = learner.accuracy(p, *test[p])
        curves[mode] = acc
    return {"answers": [(t + 1) * cfg.K for t in range(study.efficiency_rounds)],
            "random": curves["random"].mean(0).tolist(), "active": curves["active"].mean(0).tolist(),
            "cases": [f"{u.name}/{n}" for u, n in cases]}


def evaluate_and_report(study: StudyConfig, cfg: HitlConfig, users, images: dict, meta: dict,
                        out: Path) -> dict:
    from oracles import survey
    from sim.datasets import load_digits
    from studies.divergence import fid_matrix, permutation_test
    from studies.metrics import FeatureExtractor, feature_stats, frechet_distance, kid
    from studies.report import markdown_table, save_curves, save_grid_figure, save_heatmap, write_csv

    data = load_digits()
    fx = FeatureExtractor.for_digits(data=data, progress=study.progress)
    nums, seeds, names = study.numeral_list(), study.seed_list(), [u.name for u in users]
    n = study.samples
    feats = {k: fx(v[:n]) for k, v in images.items()}
    rng = np.random.default_rng(study.seed)
    mnist_feats = {}
    for d in nums:
        real = data.of(d)
        if len(real) < n:
            raise ValueError(f"only {len(real)} MNIST images of {d}; samples must be <= that for equal counts")
        mnist_feats[d] = fx(real[rng.choice(len(real), n, replace=False)])
    mnist_stats = {d: feature_stats(f) for d, f in mnist_feats.items()}

    def fid_mnist(run):
        return frechet_distance(*feature_stats(feats[run]), *mnist_stats[int(run.split("/")[1])])

    # Table 3: FID against MNIST, mean over seeds
    t3_rows, t3 = [], {}
    for d in nums:
        row = [d]
        for u in names + ["nopref"]:
            t3[(u, d)] = float(np.mean([fid_mnist(f"{u}/{d}/s{s}") for s in seeds]))
            row.append(t3[(u, d)])
        t3_rows.append(row)
    t3_headers = ["Digit", *names, "Without Preference Network"]
    nopref_best = sum(1 for d in nums if t3[("nopref", d)] <= min(t3[(u, d)] for u in names))
    kid_rows = [[d] + [float(np.mean([kid(feats[f"{u}/{d}/s{s}"], mnist_feats[d], seed=study.seed) for s in seeds]))
                       for u in names + ["nopref"]] for d in nums]

    # divergence: sets (user, seed) per numeral
    labels = np.array([i for i, _ in enumerate(names) for _ in seeds])
    mats, inter_user = [], np.zeros((len(names), len(names)))
    for d in nums:
        m = fid_matrix([feats[f"{u}/{d}/s{s}"] for u in names for s in seeds])
        mats.append(m)
        k = len(seeds)
        for i in range(len(names)):
            for j in range(len(names)):
                block = m[i * k:(i + 1) * k, j * k:(j + 1) * k]
                if i == j:  # two seeds of the same user; with one seed there is no intra-user noise
                    inter_user[i, j] += (block[~np.eye(k, dtype=bool)].mean() if k > 1 else np.nan) / len(nums)
                else:
                    inter_user[i, j] += block.mean() / len(nums)
    perm = permutation_test(mats, labels, study.permutations, seed=study.seed) if len(seeds) > 1 and len(names) > 1 else {}
    off = ~np.eye(len(names), dtype=bool)
    inter_mean = float(inter_user[off].mean()) if len(names) > 1 else float("nan")
    intra_mean = float(np.diag(inter_user).mean()) if len(seeds) > 1 else float("nan")

    # win rates judged by each oracle; survey.  Numeral-major, so that the oracles' perception
    # cache measures each set of writing once for all ten judges.
    wins = np.full((len(names), len(names), len(nums)), 0.5)
    w_nopref = np.zeros((len(names), len(nums)))
    g_idx = np.zeros((len(names), len(nums)), int)
    for t, d in enumerate(nums):
        sets = {v: np.concatenate([images[f"{v}/{d}/s{s}"] for s in seeds]) for v in names + ["nopref"]}
        for i, u in enumerate(users):
            w_nopref[i, t] = u.win_rate(sets[u.name], sets["nopref"], d)
            g_idx[i, t] = GRADES.index(survey(u, sets[u.name], sets["nopref"], d))
            for j, v in enumerate(names):
                if i != j:
                    wins[i, j, t] = u.win_rate(sets[u.name], sets[v], d)
    # NaN: no decisive comparison for a numeral
    win_nopref = {u: float(np.nanmean(w_nopref[i])) for i, u in enumerate(names)}
    grades = {u: GRADES[int(np.median(g_idx[i]))] for i, u in enumerate(names)}
    win_matrix = np.nanmean(wins, 2)  # NaN: no decisive comparison for that numeral
    h_acc = {u: float(np.mean([meta["h_accuracy"][f"{u}/{d}/s{s}"] for d in nums for s in seeds
                               if f"{u}/{d}/s{s}" in meta["h_accuracy"]] or [np.nan])) for u in names}

    # query efficiency on the discriminator-only model's writing
    eff = {}
    if study.efficiency_users > 0:
        pools = {d: images[f"nopref/{d}/s{seeds[0]}"] for d in nums[:study.efficiency_numerals]}
        eff = query_efficiency(study, cfg, users[:study.efficiency_users], pools, out)

    # -- files ---------------------------------------------------------------------------------
    write_csv(out / "table3_fid.csv", t3_headers, t3_rows)
    write_csv(out / "kid.csv", t3_headers, kid_rows)
    write_csv(out / "divergence_matrix.csv", ["user", *names], [[u, *inter_user[i]] for i, u in enumerate(names)])
    write_csv(out / "win_rates.csv", ["user (judge)", "vs without preference", *[f"vs {v}" for v in names]],
              [[u, win_nopref[u], *win_matrix[i]] for i, u in enumerate(names)])
    survey_counts = {g: sum(1 for v in grades.values() if v == g) for g in GRADES}
    write_csv(out / "table2_survey.csv", ["participants", *GRADES], [[len(names), *survey_counts.values()]])
    per_num_rows = []
    for d, m in zip(nums, mats):
        from studies.divergence import ratio

        inter, intra, r = ratio(m, labels)  # one seed: intra and ratio NaN; one user: inter NaN
        per_num_rows.append([d, inter, intra, r])
    write_csv(out / "divergence_by_numeral.csv", ["numeral", "inter-user FID", "intra-user FID", "ratio"], per_num_rows)
    figs = {}
    for u in names + ["nopref"]:
        figs[u] = np.stack([images[f"{u}/{d}/s{seeds[0]}"][:16, 0] for d in nums])
    save_grid_figure(out / "samples.png", figs, "Final writing per user (rows: numerals; 16 samples each, seed "
                     f"{seeds[0]})", ncols=4)
    for u in names + ["nopref"]:
        save_grid_figure(out / "samples" / f"{u}.png", {u: figs[u]}, f"{u}", ncols=1)
    if len(names) > 1:
        save_heatmap(out / "divergence.png", inter_user, names, "FID between users' writing (diagonal: two seeds "
                     "of one user), mean over numerals")
    curves = meta["curves"]
    T = len(curves[0]["d_fake"])
    it = list(range(T))
    save_curves(out / "learning_curves.png", {
        "D(real), mean over groups": (it, np.mean([c["d_real"] for c in curves], 0)),
        "D(fake), mean over groups": (it, np.mean([c["d_fake"] for c in curves], 0)),
    }, "Discriminator output during training", "iteration i", "D")
    h_curve = [c["h_accuracy"] for c in curves if c["h_accuracy"]]
    if h_curve:
        xs = [x for x, _ in h_curve[0]]
        ys = np.array([[y for _, y in c] for c in h_curve], np.float64)
        seen = np.isfinite(ys).sum(0)  # a round where no group had a decisive answer stays NaN
        mean_acc = np.where(seen > 0, np.nansum(ys, 0) / np.maximum(seen, 1), np.nan)
        save_curves(out / "preference_curve.png", {"H training accuracy (mean over groups)": (
            xs, mean_acc)}, "Preference network during training",
            "iteration i", "accuracy on the minibatch")
    if eff:
        save_curves(out / "query_efficiency.png", {"random pairs (paper)": (eff["answers"], eff["random"]),
                                                   "active (ensemble disagreement)": (eff["answers"], eff["active"])},
                    "H's held-out accuracy against answers", "answers", "accuracy")
        write_csv(out / "query_efficiency.csv", ["answers", "random", "active"],
                  list(zip(eff["answers"], eff["random"], eff["active"])))

    findings = {
        "nopref_smallest_fid_numerals": nopref_best, "numerals": len(nums),
        "inter_user_fid": inter_mean, "intra_user_fid": intra_mean,
        "divergence_ratio": inter_mean / intra_mean if intra_mean and np.isfinite(intra_mean) else float("nan"),
        "permutation": perm, "win_rate_vs_nopref": win_nopref, "win_matrix": win_matrix.tolist(),
        "survey": grades, "h_accuracy": h_acc, "table3": {f"{u}/{d}": v for (u, d), v in t3.items()},
        "query_efficiency": eff, "answers": meta["answers"],
    }
    json.dump(findings, open(out / "findings.json", "w"), indent=1, default=float)

    lines = ["# Ten-user study (paper 000, section IV)", "",
             f"Users: {', '.join(names)}; numerals {nums}; seeds {seeds}; writer `{study.writer}`; "
             f"T={cfg.T}, H={cfg.H}, S={cfg.S}, K={cfg.K}, N={cfg.N}; {cfg.queries_per_run} answers per user and "
             f"numeral; FID on {n} samples per set against {n} MNIST digits (features of a digit classifier, "
             f"float64). Training: {sum(meta['seconds']):.0f} s of worker time.", "",
             *(["**Upper-bound ablation (`--reward oracle`)**: G was rewarded by each oracle user's true "
                "utility in place of the preference network H; H still learned from the answers.", ""]
               if study.reward == "oracle" else []),
             *(["**Descriptor H (`--h_model descriptors`)**: H was a Bradley-Terry model linear in the style "
                "descriptors and their squares (`oracles.style.descriptors`), fitted to the answers, in place "
                "of the paper's CNN: it reads what the oracles measure, and learns from the answers which way "
                "and how much each user cares.", ""]
               if study.h_model == "descriptors" else []),
             "## Findings", "",
             f"- The without-preference model has the smallest FID in {nopref_best} of {len(nums)} numerals "
             f"(paper: 8 of 10).",
             (f"- Mean inter-user FID {inter_mean:.2f} against intra-user (two seeds) FID {intra_mean:.2f}: ratio "
              f"{findings['divergence_ratio']:.2f}" + (f"; permutation test p = {perm['p_value']:.4g} "
                                                      f"({perm['permutations']} permutations, null mean ratio "
                                                      f"{perm['null_mean']:.2f})." if perm else ".")
              if len(seeds) > 1 else
              f"- Mean inter-user FID {inter_mean:.2f}; the intra-user noise (and so the ratio) needs at least "
              f"two seeds (--seeds 0,1)."),
             f"- Own-model win rate against the without-preference model: min {min(win_nopref.values()):.2f}, "
             f"mean {np.mean(list(win_nopref.values())):.2f} (per user below).", "",
             "## Table 3: FID against MNIST (smallest per row in bold)", "",
             markdown_table(t3_headers, t3_rows, bold_min=True), "",
             "KID beside it: `kid.csv`.", "",
             "## Table 2: satisfaction survey", "",
             markdown_table(["participants", *GRADES], [[len(names), *survey_counts.values()]]), "",
             "Each oracle grades each numeral by the rule of `oracles.survey` and reports the median grade.", "",
             "| user | grade | own win rate vs without preference | H held-out accuracy |", "|---|---|---|---|",
             *[f"| {u} | {grades[u]} | {win_nopref[u]:.2f} | {h_acc[u]:.2f} |" for u in names], "",
             "## Divergence of styles", "",
             "Mean FID between users' writing over numerals (diagonal: between two seeds of the same user): "
             "`divergence_matrix.csv`, `divergence.png`; per numeral: `divergence_by_numeral.csv`.", "",
             markdown_table(["numeral", "inter-user FID", "intra-user FID", "ratio"], per_num_rows), "",
             "## Win rates (row: the judging oracle's own model against column's model)", "",
             markdown_table(["judge", "vs without preference", *names],
                            [[u, win_nopref[u], *win_matrix[i]] for i, u in enumerate(names)]), ""]
    if eff:
        lines += ["## Query efficiency", "",
                  f"H's accuracy on held-out pairs of the without-preference writing, mean over {eff['cases']}:", "",
                  markdown_table(["answers", "random", "active"],
                                 [row for k, row in enumerate(zip(eff["answers"], eff["random"], eff["active"]))
                                  if k % 5 == 4]), "",
                  "![query efficiency](query_efficiency.png)", ""]
    lines += ["## Figures", "", "![samples](samples.png)", "", "![learning curves](learning_curves.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    return findings


def run_study(study: StudyConfig, base: HitlConfig | None = None) -> dict:
    import torch

    from oracles import load_panel

    torch.set_num_threads(1)  # small tensors: one thread per process is fastest on few cores
    out = Path(study.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = hitl_config(study, base or HitlConfig())
    users = load_panel(study.panel or None)
    if study.users:
        wanted = [u.strip() for u in study.users.split(",") if u.strip()]
        known = {u.name: u for u in users}
        bad = [w for w in wanted if w not in known]
        if bad:
            raise ConfigError(f"unknown user(s) {', '.join(bad)}; the panel has: {', '.join(known)}")
        users = [known[w] for w in wanted]
    identity = {"study": {k: v for k, v in asdict(study).items() if k not in ("workers", "progress", "ray", "out")},
                "hitl": asdict(cfg)}
    ident_path = out / "study.json"
    if ident_path.exists() and json.load(open(ident_path)) != identity:
        raise ConfigError(f"{out} holds a study with other settings; choose another --out or the same settings")
    json.dump(identity, open(ident_path, "w"), indent=1)
    runs = plan_runs(study, [u.name for u in users])
    t0 = time.time()
    dirs = run_training(study, cfg, runs, out)
    t_train = time.time() - t0
    images, meta = load_results(dirs)
    findings = evaluate_and_report(study, cfg, users, images, meta, out)
    findings["wall_seconds"] = {"training": t_train, "total": time.time() - t0}
    json.dump(findings, open(out / "findings.json", "w"), indent=1, default=float)
    return findings


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m studies.ten_users", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="TOML/JSON file with [study] and [hitl] tables")
    add_dataclass_args(ap, StudyConfig)
    group = ap.add_argument_group("Algorithm 2 hyperparameters (HitlConfig)")
    add_dataclass_args(group, HitlConfig, prefix="hitl-")
    args = ap.parse_args(argv)
    try:
        study = resolve(StudyConfig, args, section="study")
        base = resolve(HitlConfig, args, section="hitl", prefix="hitl-")
        t0 = time.time()
        f = run_study(study, base)
    except ConfigError as exc:
        ap.error(str(exc))
    print(f"report: {Path(study.out) / 'report.md'}  ({time.time() - t0:.0f} s)")
    print(f"without-preference smallest FID: {f['nopref_smallest_fid_numerals']}/{f['numerals']}; "
          f"inter/intra-user FID {f['inter_user_fid']:.2f}/{f['intra_user_fid']:.2f}; "
          f"own-model win rate vs without preference: min {min(f['win_rate_vs_nopref'].values()):.2f}")


if __name__ == "__main__":
    main()

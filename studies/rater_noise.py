"""``python -m studies.rater_noise``: how much rater noise the ten-user protocol survives.

A reduced ten-user study (``studies.ten_users``: its plan, training, evaluation and report, run
by :func:`studies.ten_users.cli.run_study`) is run once with the panel as it is (the baseline:
every behaviour off) and once per level of each human-like behaviour of ``oracles.users``,
given to every user of the panel:

==================  ===========================================================================
behaviour           a level ``L`` sets, on every user
==================  ===========================================================================
``position_bias``   ``position_bias = L``: P(Left) - P(Right) on a pair of equal utility
``fatigue``         ``fatigue = L`` (mistake rate added per 100 answers of a session) and
                    ``fatigue_neither = L / 2`` (share of Neither added per 100 answers)
``drift``           every axis's ``drift = L * scale``: its target moves L scales per 100 answers
``inconsistency``   ``inconsistency = L``: a pair asked twice is answered differently at rate L
``skip``            ``skip_threshold = L``: Neither when the utility gap is at most L
==================  ===========================================================================

For each it reports the own-model win rate against the discriminator-only model (mean over
users; judged by each user's taste at the start, as the ten-user study judges), H's held-out
agreement with the true utility (mean over users), and the inter/intra-user FID divergence
ratio, against the level: ``report.md``, ``rater_noise.csv`` and ``rater_noise.png`` in the
output folder, each study's own report in a folder below it.  An interrupted run continues
where it stopped (each study resumes from its folder).
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.config import ConfigError, add_dataclass_args, check_sections, option_name, resolve
from sim.errors import Parser, one_error_path

BEHAVIOURS = ("position_bias", "fatigue", "drift", "inconsistency", "skip")
# the most each behaviour's level may be (oracles.users.LIMITS of what it sets)
MOST = {"position_bias": 0.999, "fatigue": 1.0, "drift": 1e3, "inconsistency": 0.5, "skip": 1e3}
METRICS = (("win_rate", "own-model win rate vs without preference"),
           ("h_agreement", "H's held-out agreement with the true utility"),
           ("divergence_ratio", "inter/intra-user FID ratio"))


@dataclass
class RaterNoiseConfig:
    panel: str = ""  # panel file ("" = the default ten users)
    users: str = "Ada,Ben,Cleo"  # the users of every study (at least two: the divergence needs them)
    numerals: str = "3"  # comma-separated numerals of every study
    seeds: str = "0,1"  # two seeds: the intra-user noise of the divergence ratio
    scale: float = 0.25  # fraction of the paper's T and H (0.25: T = 200, H = 125, 70 answers per run)
    samples: int = 128  # final samples per run for FID and the win rates
    permutations: int = 200  # label permutations of the divergence ratio's test
    behaviours: str = ",".join(BEHAVIOURS)  # comma-separated behaviours to vary, one at a time
    position_bias: str = "0.3,0.6"  # levels of each behaviour, beyond the baseline (off)
    fatigue: str = "0.25,0.5"  # fatigue levels: mistakes added per 100 answers
    drift: str = "1,3"  # drift levels: axis scales the targets move per 100 answers
    inconsistency: str = "0.1,0.3"  # inconsistency levels: a repeated pair answered otherwise at this rate
    skip: str = "0.3,1"  # skip levels: Neither when the utility gap is at most this
    groups: int = 2  # training groups of every study (it fixes the numbers)
    workers: int = 2  # processes training the groups (does not change the numbers)
    seed: int = 0  # seed of every study's evaluation
    out: str = "runs/rater_noise"  # the folder of the report and of every study
    progress: bool = True  # progress on stderr

    def __post_init__(self):
        unknown = [b for b in self.behaviour_list() if b not in BEHAVIOURS]
        if unknown:
            raise ConfigError(f"behaviours: unknown {', '.join(unknown)}; choose from {', '.join(BEHAVIOURS)}")
        if len(self.behaviour_list()) != len(set(self.behaviour_list())):
            raise ConfigError(f"behaviours: a behaviour appears twice in {self.behaviours!r}")
        for b in self.behaviour_list():
            self.levels(b)
        self.study(self.out, "").user_list()
        if len([u for u in self.users.split(",") if u.strip()]) < 2:
            raise ConfigError(f"users: the divergence ratio needs at least two users; got {self.users!r}")

    def behaviour_list(self) -> list[str]:
        return [b.strip() for b in self.behaviours.split(",") if b.strip()]

    def levels(self, behaviour: str) -> list[float]:
        text = getattr(self, behaviour)
        try:
            levels = [float(x) for x in str(text).split(",") if x.strip()]
        except ValueError:
            raise ConfigError(f"{option_name(behaviour)}: levels must be comma-separated numbers; "
                              f"got {text!r}") from None
        lo = -MOST[behaviour] if behaviour in ("position_bias", "drift") else 0.0
        bad = [v for v in levels if not (np.isfinite(v) and lo <= v <= MOST[behaviour] and v != 0.0)]
        if not levels or bad:
            raise ConfigError(f"{option_name(behaviour)}: levels must be non-zero numbers "
                              f"in [{lo:g}, {MOST[behaviour]:g}] (0 is the baseline); got {text!r}")
        return levels

    def study(self, out, panel: str):
        """The reduced ten-user study of one level."""
        from studies.ten_users.config import StudyConfig

        return StudyConfig(panel=panel, users=self.users, numerals=self.numerals, seeds=self.seeds, scale=self.scale,
                           samples=self.samples, permutations=self.permutations, efficiency_users=0,
                           groups=self.groups, workers=self.workers, seed=self.seed, out=str(out),
                           progress=self.progress)


def with_behaviour(user, behaviour: str, level: float):
    """``user`` with one behaviour at ``level`` (see the module's table)."""
    if behaviour == "position_bias":
        return dataclasses.replace(user, position_bias=level)
    if behaviour == "fatigue":
        return dataclasses.replace(user, fatigue=level, fatigue_neither=level / 2)
    if behaviour == "drift":
        return dataclasses.replace(user, axes=tuple(dataclasses.replace(a, drift=level * a.scale) for a in user.axes))
    if behaviour == "inconsistency":
        return dataclasses.replace(user, inconsistency=level)
    if behaviour == "skip":
        return dataclasses.replace(user, skip_threshold=level)
    raise ConfigError(f"unknown behaviour {behaviour!r}; choose from {', '.join(BEHAVIOURS)}")


def metrics(findings: dict) -> dict[str, float]:
    """The three numbers of one study's findings."""
    return {"win_rate": float(np.nanmean(list(findings["win_rate_vs_nopref"].values()))),
            "h_agreement": float(np.nanmean(list(findings["h_accuracy"].values()))),
            "divergence_ratio": float(findings["divergence_ratio"])}


def run(cfg: RaterNoiseConfig) -> list[dict]:
    """Every study of the grid; returns one row per (behaviour, level) with the baseline first."""
    from oracles.panel import load_panel, save_panel
    from studies.ten_users.cli import check_study, run_study, select_users
    from studies.ten_users.config import hitl_config
    from hitl.config import HitlConfig

    out = Path(cfg.out)
    base_study = cfg.study(out / "baseline", cfg.panel)
    users = select_users(base_study)  # the panel and the users are checked before any work
    check_study(base_study, hitl_config(base_study, HitlConfig()), users)
    panel = load_panel(cfg.panel or None)
    grid = [("baseline", 0.0)] + [(b, v) for b in cfg.behaviour_list() for v in cfg.levels(b)]
    rows = []
    for behaviour, level in grid:
        t0 = time.time()
        if behaviour == "baseline":
            study = base_study
        else:
            where = out / behaviour / f"{level:g}"
            where.mkdir(parents=True, exist_ok=True)
            panel_file = save_panel([with_behaviour(u, behaviour, level) for u in panel], where / "panel.toml",
                                    title=f"{behaviour} at {level:g}")
            study = cfg.study(where, str(panel_file))
        if cfg.progress:
            print(f"[rater_noise] {behaviour} {level:g}: {study.out}", flush=True)
        findings = run_study(study)
        rows.append({"behaviour": behaviour, "level": level, **metrics(findings), "seconds": time.time() - t0})
    return rows


def write_report(cfg: RaterNoiseConfig, rows: list[dict], seconds: float) -> dict:
    from studies.report import markdown_table, write_csv
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(cfg.out)
    headers = ["behaviour", "level", *[m for m, _ in METRICS]]
    table = [[r["behaviour"], r["level"], *[r[m] for m, _ in METRICS]] for r in rows]
    write_csv(out / "rater_noise.csv", headers + ["seconds"], [t + [r["seconds"]] for t, r in zip(table, rows)])
    base = rows[0]
    behaviours = cfg.behaviour_list()
    fig, axes = plt.subplots(len(METRICS), len(behaviours), figsize=(3.2 * len(behaviours), 2.6 * len(METRICS)),
                             squeeze=False, sharey="row")
    for j, b in enumerate(behaviours):
        pts = [(0.0, base)] + [(r["level"], r) for r in rows if r["behaviour"] == b]
        pts.sort(key=lambda p: p[0])
        for i, (m, label) in enumerate(METRICS):
            ax = axes[i, j]
            ax.plot([p[0] for p in pts], [p[1][m] for p in pts], "o-")
            ax.axhline(base[m], color="grey", lw=0.8, ls=":")
            if i == 0:
                ax.set_title(b)
            if i == len(METRICS) - 1:
                ax.set_xlabel("level")
            if j == 0:
                ax.set_ylabel(label, fontsize=8)
    fig.suptitle(f"Rater noise: users {cfg.users}, numerals {cfg.numerals}, seeds {cfg.seeds}, scale {cfg.scale}")
    fig.tight_layout()
    fig.savefig(out / "rater_noise.png", dpi=110)
    plt.close(fig)
    lines = ["# Rater noise: how much of it the protocol survives", "",
             f"A reduced ten-user study (users {cfg.users}; numerals {cfg.numerals}; seeds {cfg.seeds}; scale "
             f"{cfg.scale}; {cfg.samples} samples per run) per level of each human-like behaviour of the oracle users "
             "(`oracles.users`), given to every user; level 0 is the baseline (every behaviour off).  Win rates "
             "and H's agreement are judged by each user's taste at the start of its session.  Total "
             f"{seconds:.0f} s.", "",
             markdown_table(headers, table), "",
             "What a level sets: `position_bias` = L; `fatigue` = L and `fatigue_neither` = L/2 per 100 answers; "
             "every axis's `drift` = L scales per 100 answers; `inconsistency` = L; `skip_threshold` = L.", "",
             "![rater noise](rater_noise.png)", "",
             "Each study's own report: `baseline/report.md`, `BEHAVIOUR/LEVEL/report.md`.", ""]
    (out / "report.md").write_text("\n".join(lines))
    findings = {"rows": rows, "seconds": seconds, "config": dataclasses.asdict(cfg)}
    (out / "rater_noise.json").write_text(json.dumps(findings, indent=1, default=float))
    return findings


def main(argv=None):
    ap = Parser(prog="python -m studies.rater_noise", description=__doc__.split("\n")[0])
    ap.add_argument("--config", help="TOML/JSON file with a [rater_noise] table")
    add_dataclass_args(ap, RaterNoiseConfig)
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        check_sections(args.config, ("rater_noise",))
        cfg = resolve(RaterNoiseConfig, args, section="rater_noise")
        t0 = time.time()
        rows = run(cfg)
        write_report(cfg, rows, time.time() - t0)
    print(f"report: {Path(cfg.out) / 'report.md'}  ({time.time() - t0:.0f} s)")
    for r in rows:
        print(f"  {r['behaviour']:>13} {r['level']:<6g} win {r['win_rate']:.2f}  H {r['h_agreement']:.2f}  "
              f"ratio {r['divergence_ratio']:.2f}")


if __name__ == "__main__":
    main()

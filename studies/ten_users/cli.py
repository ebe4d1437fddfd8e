"""``run_study`` (check, plan, train, evaluate, report) and the command line of the ten-user study.

Everything a study can be refused for is checked before its first iteration (:func:`check_study`):
every option and config field, the panel and its users, the persons at the terminal, the sample
counts against the data, the Ray address.  Then the study holds its output folder
(``OUT/.lock``: a second study there says who holds it), removes temp files a killed run left,
and claims its comparison log (a log of another study is refused).  On the command line, any of
these refusals, a refused log or checkpoint and a full disk end with exit status 2 and one line
(``sim.errors.one_error_path``; ``--debug`` shows the traceback).
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict
from pathlib import Path

from hitl.budget import check_budget
from hitl.config import HitlConfig
from hitl.runs import NOPREF
from sim.config import ConfigError, add_dataclass_args, check_sections, given_values, load_file, resolve
from sim.errors import Parser, one_error_path
from sim.files import Lock, remove_stale_temps, write_atomic
from sim.progress import Phase, display_mode
from studies.ten_users.config import StudyConfig, hitl_config
from studies.ten_users.cost import memory_summary, peak_rss_bytes, training_cpu_seconds
from studies.ten_users.evaluate import evaluate, evaluation_steps, load_results
from studies.ten_users.plan import LOCK, LOG, plan_jobs, plan_runs, split_groups
from studies.ten_users.progress import StudyMonitor
from studies.ten_users.report import report_steps, write_report
from studies.ten_users.train import check_checkpoints, concurrent_groups, run_training

# options of the study that do not change its numbers (left out of its identity)
_NOT_IDENTITY = ("workers", "progress", "quiet", "progress_every", "logger", "log_every", "ray", "out")


def _listed(names: list[str], most: int = 10) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def select_users(study: StudyConfig):
    """The panel's users the study trains (``--users``, in that order; all by default)."""
    from oracles import load_panel

    users = load_panel(study.panel or None)
    if any(u.name == NOPREF for u in users):
        raise ConfigError(f"{study.panel or 'the panel'}: the user name {NOPREF!r} is reserved for the runs "
                          "without a preference network")
    wanted = study.user_list()
    if not wanted:
        return users
    known = {u.name: u for u in users}
    bad = [w for w in wanted if w not in known]
    if bad:
        raise ConfigError(f"unknown user(s) {', '.join(bad)}; the panel has: {_listed(list(known))}")
    return [known[w] for w in wanted]


def check_study(study: StudyConfig, cfg: HitlConfig, users) -> None:
    """What the options alone cannot say, checked before any work: the persons at the terminal
    are users of the study, the data has enough images for ``samples``, the query-efficiency
    experiment has enough writing, the Ray address answers."""
    names = [u.name for u in users]
    strangers = [h for h in study.human_list() if h not in names]
    if strangers:
        raise ConfigError(f"--human {', '.join(strangers)}: not a user of this study; its users: {_listed(names)}")
    from sim.datasets import load_digits

    labels = load_digits().labels
    for d in study.numeral_list():
        have = int((labels == d).sum())
        if study.samples > have:
            raise ConfigError(f"--samples {study.samples}: the data has {have} images of numeral {d}, and FID "
                              f"compares equal counts: samples must be <= {have}")
    if study.efficiency_users and study.efficiency_numerals and study.samples // 2 < cfg.N:
        raise ConfigError(f"--samples {study.samples}: the query-efficiency experiment shows N={cfg.N} images drawn "
                          f"from half the samples: samples must be >= {2 * cfg.N} (or --efficiency-users 0)")
    groups = split_groups(plan_runs(study, names), study.groups)
    at_once = 1 if study.ray else concurrent_groups(study, groups)  # with Ray, a group per machine: bound each
    check_budget(max(len(g) for g in groups), cfg, at_once, "the study's training")
    if study.ray:
        from hitl.distributed import check_address, require_ray

        require_ray()
        check_address(study.ray)


def study_identity(study: StudyConfig, cfg: HitlConfig) -> dict:
    """What the study's numbers depend on (``study.json``)."""
    return {"study": {k: v for k, v in asdict(study).items() if k not in _NOT_IDENTITY}, "hitl": cfg.identity()}


def log_settings(identity: dict, study: StudyConfig) -> dict:
    """The settings bound to every answer of the study (``hitl.log``): its identity and the
    panel's content (an edited panel file answers differently under the same name)."""
    from oracles.panel import DEFAULT_PANEL

    panel = Path(study.panel) if study.panel else DEFAULT_PANEL
    return {**identity, "panel_sha256": hashlib.sha256(panel.read_bytes()).hexdigest()}


def _same_study(ident_path: Path, identity: dict) -> None:
    if not ident_path.exists():
        return
    try:
        held = json.loads(ident_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ConfigError(f"{ident_path} is not a study's settings (not JSON); choose another --out") from None
    if held != identity:
        raise ConfigError(f"{ident_path.parent} holds a study with other settings; choose another --out or the same "
                          "settings")


def run_study(study: StudyConfig, base: HitlConfig | None = None) -> dict:
    import torch

    from hitl.log import ComparisonLog

    torch.set_num_threads(1)  # small tensors: one thread per process is fastest on few cores
    cfg = hitl_config(study, base or HitlConfig())
    users = select_users(study)
    check_study(study, cfg, users)
    out = Path(study.out)
    with Lock(out / LOCK, "the study", subject=f"the study folder {out}"):
        remove_stale_temps(out)  # a killed run's half-written files
        identity = study_identity(study, cfg)
        ident_path = out / "study.json"
        _same_study(ident_path, identity)
        settings = log_settings(identity, study)
        with ComparisonLog(out / LOG, settings=settings) as log:
            log.claim_for_study()  # a log of another study is refused before anything is written
            if log.count():  # a resumed study trains on no answer whose chain does not verify
                log.verify()
        write_atomic(ident_path, json.dumps(identity, indent=1).encode())
        runs = plan_runs(study, [u.name for u in users])
        # progress on stderr (bars on a terminal, timestamped lines elsewhere, none with --quiet):
        # it reads what the computation writes and changes no number
        mode = display_mode(quiet=not study.shows_progress())
        jobs = plan_jobs(study, cfg, runs, out, json.dumps(settings))
        check_checkpoints(jobs)  # every group's, before any group trains
        t0 = time.time()
        with StudyMonitor(jobs, concurrent_groups(study, jobs), mode, study.progress_every):
            dirs = run_training(study, jobs)
        t_train = time.time() - t0
        images, meta = load_results(dirs)
        t1, c1 = time.time(), time.process_time()
        with Phase("evaluation", evaluation_steps(study, images), mode) as phase:
            ev = evaluate(study, cfg, users, images, meta, phase)
        t2, c2 = time.time(), time.process_time()
        # CPU seconds: each group's parts of Algorithm 2 (summed over groups), then this
        # process's evaluation and report
        parts: dict[str, float] = {}
        for g in meta["cpu_seconds"]:
            for k, v in g.items():
                parts[k] = parts.get(k, 0.0) + v
        # and what each group's process spent besides Algorithm 2's parts: the final samples,
        # H's agreement measures, building the networks, checkpoints (a resumed group: its last
        # process only, so at least 0)
        besides = sum(max(total - training_cpu_seconds(g), 0.0)
                      for total, g in zip(meta["group_cpu_seconds"], meta["cpu_seconds"]))
        cost = {"cpu_seconds": {"training_by_part": parts, "groups_besides_training": besides,
                                "evaluation": c2 - c1},
                "wall_seconds": {"training": t_train, "evaluation": t2 - t1},
                "memory": memory_summary(meta["peak_rss_bytes"], concurrent_groups(study, jobs), peak_rss_bytes())}
        with Phase("report", report_steps(ev, meta), mode) as phase:
            findings = write_report(study, cfg, ev, images, meta, out, users=users, cost=cost, phase=phase)
        findings["wall_seconds"] = {"training": t_train, "evaluation": t2 - t1, "report": time.time() - t2,
                                    "total": time.time() - t0}
        findings["cpu_seconds"] = {**cost["cpu_seconds"], "report": time.process_time() - c2}
        write_atomic(out / "findings.json", json.dumps(findings, indent=1, default=float).encode())
    return findings


def parse_configs(args) -> tuple[StudyConfig, HitlConfig]:
    """The study's and the learner's settings: defaults < ``--config`` file < options.  The
    writer has one owner, ``--writer`` (``[study] writer``): a ``--hitl-writer`` (``[hitl]
    writer``) that says otherwise is an error, not silently overwritten.  A file holds only
    ``[study]`` and ``[hitl]`` tables."""
    check_sections(args.config, ("study", "hitl"))
    study = resolve(StudyConfig, args, section="study")
    base = resolve(HitlConfig, args, section="hitl", prefix="hitl-")
    fixed = sorted(set(given_values(HitlConfig, args, section="hitl", prefix="hitl-")) & {"T", "H"})
    if study.scale != 1.0 and fixed:  # --scale sets T and H from the paper's: one owner each
        raise ConfigError(f"--scale {study.scale:g} sets T and H as that fraction of the paper's 800 and 500, and "
                          f"{' and '.join(f'--hitl-{k}' for k in fixed)} sets them too: give one of the two")
    file_hitl = load_file(args.config).get("hitl", {}) if args.config else {}
    given = getattr(args, "hitl-writer", None) is not None or (isinstance(file_hitl, dict) and "writer" in file_hitl)
    if given and base.writer != study.writer:
        raise ConfigError(f"the study's writer is set by --writer (or [study] writer) alone: --hitl-writer "
                          f"{base.writer} conflicts with --writer {study.writer}; use --writer {base.writer}")
    return study, base


def main(argv=None):
    from studies import ten_users
    from studies.provenance import Stopwatch, command_line, write_stamp

    watch = Stopwatch()
    ap = Parser(prog="python -m studies.ten_users", description=ten_users.__doc__.split("\n\n")[0],
                usage="%(prog)s [options]")
    ap.add_argument("--config", help="TOML/JSON file with [study] and [hitl] tables")
    add_dataclass_args(ap, StudyConfig, title="study")
    add_dataclass_args(ap, HitlConfig, prefix="hitl-", title="learner: Algorithm 2's hyperparameters (HitlConfig)")
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug, resumes=True):
        study, base = parse_configs(args)
        t0 = time.time()
        f = run_study(study, base)
        write_stamp(Path(study.out), watch, command_line("python -m studies.ten_users", argv))
    print(f"report: {Path(study.out) / 'report.md'}  ({time.time() - t0:.0f} s)")
    print(f"without-preference smallest FID: {f['nopref_smallest_fid_numerals']}/{f['numerals']}; "
          f"inter/intra-user FID {f['inter_user_fid']:.2f}/{f['intra_user_fid']:.2f}; "
          f"own-model win rate vs without preference: min {min(f['win_rate_vs_nopref'].values()):.2f}")

"""``python -m studies.clone``: a person's logged answers fitted into a panel user (a clone).

    python -m studies.clone --log runs/ada.sqlite --user Ada --out ada.toml
    python -m studies.clone --log runs/ten_users/comparisons.sqlite --out panel.toml   # every user

reads a comparison log (``hitl.log``: its chain verified first), fits each user by maximum
likelihood (:mod:`oracles.fit`) on all but a held-out share of their answers, prints the
held-out agreement with its 95% interval (and says when it is no better than chance), and writes
a panel file that any study takes (``python -m studies.ten_users --panel ada.toml``).  It lives
in ``studies`` because reading the log is the learner's side (``hitl.log``), which ``oracles``
may not import (DESIGN.md); the fit itself is ``oracles.fit``.

A log that is not a comparison log or whose chain is broken, a user not in the log, and too few
answers to fit (of a user named with ``--user``; without it, such a user is skipped and said so)
end the command with one line and exit status 2.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.config import ConfigError, add_dataclass_args, check_sections, resolve
from sim.errors import Parser, one_error_path


@dataclass
class CloneConfig:
    log: str = ""  # the comparison log (required)
    user: str = ""  # comma-separated users of the log; "" = every user
    out: str = ""  # the panel file to write (.toml or .json; required)
    held_out: float = 0.25  # share of each user's answers held out to score the fit
    seed: int = 0  # the held-out split and the fit's random starts

    def __post_init__(self):
        if not self.log:
            raise ConfigError("--log is required: the comparison log to fit")
        if not self.out:
            raise ConfigError("--out is required: the panel file to write (.toml or .json)")
        if Path(self.out).suffix.lower() not in (".toml", ".json"):
            raise ConfigError(f"--out {self.out}: a panel file must end in .toml or .json")
        if not 0.0 < self.held_out < 1.0:
            raise ConfigError(f"--held-out must lie in (0, 1); got {self.held_out}")


def read_answers(log, user: str):
    """A user's answers in a log as :class:`oracles.fit.Comparisons`."""
    from oracles.fit import Comparisons

    rows = log.answers(user=user)
    return Comparisons(np.stack([r.left[0] for r in rows]), np.stack([r.right[0] for r in rows]),
                       [r.numeral for r in rows], [r.answer for r in rows])


def _say(text: str) -> None:
    print(text, flush=True)


def clone_log(cfg: CloneConfig, echo=_say) -> list:
    """Every asked user of the log fitted (see module doc); returns the :class:`oracles.fit.Clone`\\ s."""
    from hitl.log import ComparisonLog, LogError
    from oracles.fit import FitError, clone
    from oracles.panel import save_panel

    path = Path(cfg.log)
    if not path.is_file():
        raise LogError(f"no comparison log at {path}")
    with ComparisonLog(path, create=False) as log:
        verified = log.verify()  # a corrupt or edited log is refused before any work
        present = log.users()
        wanted = [u.strip() for u in cfg.user.split(",") if u.strip()] or present
        missing = [u for u in wanted if u not in present]
        if missing:
            raise ConfigError(f"user(s) {', '.join(missing)} not in {path}; it holds answers of: "
                              f"{', '.join(present) or 'nobody'}")
        data = {u: read_answers(log, u) for u in wanted}
    echo(f"{path}: {verified.rows} answers, the chain is intact (head {verified.head})")
    clones = []
    for u, c in data.items():
        try:
            cl = clone(c, u, cfg.held_out, cfg.seed,
                       description=f"cloned from {len(c)} answers in {path.name} (oracles.fit)")
        except FitError as exc:
            if cfg.user:  # a user asked for by name must be fitted
                raise
            echo(f"{u}: skipped: {exc}")
            continue
        counts = ", ".join(f"{v} {k}" for k, v in cl.counts.items())
        f = cl.fit
        echo(f"{u}: {len(c)} answers ({counts}); fitted on {cl.fitted_on} ({f.answers} Left/Right between "
             f"legible images); {cl.verdict()}")
        echo("  " + ", ".join(f"{m} -> {f.targets[m]:+.2f}z (w {f.weights[m]:.2f} +- {f.weight_se[m]:.2f})"
                              for m in f.targets if f.weights[m] >= 1e-4))
        echo(f"  mistake rate {f.mistake_rate:.3f}, position bias {f.position_bias:+.3f}, Both below "
             f"{f.user.both_threshold:.3f}, skip below {f.user.skip_threshold:.3f}")
        clones.append(cl)
    if not clones:
        raise FitError(f"{path}: no user of the log has answers enough to fit")
    out = save_panel([cl.fit.user for cl in clones], cfg.out, title=f"cloned from {path.name}")
    echo(f"wrote {out}: run it with --panel {out}")
    return clones


def main(argv=None):
    ap = Parser(prog="python -m studies.clone", description=__doc__.split("\n")[0])
    ap.add_argument("--config", help="TOML/JSON file with a [clone] table")
    add_dataclass_args(ap, CloneConfig)
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        check_sections(args.config, ("clone",))
        clone_log(resolve(CloneConfig, args, section="clone"))


if __name__ == "__main__":
    main()

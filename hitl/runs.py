"""Training runs and their names: one place that makes and parses them.

A run is one (user, numeral, seed) of Algorithm 2: a user's preference network for one numeral
(or, with no user, the discriminator-only framework, named ``nopref``).  Its name,
``"<user>/<numeral>/s<seed>"`` (e.g. ``"Ada/3/s0"``, ``"nopref/3/s1"``), keys the run
everywhere: the comparison log, checkpoints, the study's tables, and the oracle users' answer
noise.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

NOPREF = "nopref"  # the user part of a discriminator-only run's name
_NAME = re.compile(r"^(?P<user>[^/]+)/(?P<numeral>\d)/s(?P<seed>-?\d+)$")


def run_name(user: str, numeral: int, seed: int) -> str:
    """``"<user>/<numeral>/s<seed>"``; ``user=""`` names the discriminator-only run."""
    user = user or NOPREF
    if "/" in user:
        raise ValueError(f"a user name may not contain '/': {user!r}")
    return f"{user}/{int(numeral)}/s{int(seed)}"


def parse_run_name(name: str) -> tuple[str, int, int]:
    """``"Ada/3/s0"`` -> ``("Ada", 3, 0)``; the discriminator-only run's user is ``""``."""
    m = _NAME.match(name)
    if m is None:
        raise ValueError(f"not a run name (user/numeral/s<seed>): {name!r}")
    user = m["user"]
    return ("" if user == NOPREF else user), int(m["numeral"]), int(m["seed"])


@dataclass(frozen=True)
class RunSpec:
    """One training run: a user's preference network (or none) for one numeral."""

    run: str  # unique name, see run_name
    numeral: int
    user: str = ""  # whose answers train H; "" for the discriminator-only framework
    preference: bool = True
    seed: int = 0

    @classmethod
    def of(cls, user: str, numeral: int, seed: int = 0) -> "RunSpec":
        """The run of ``user`` (``""``: discriminator-only) for ``numeral`` and ``seed``, named by run_name."""
        return cls(run_name(user, numeral, seed), int(numeral), user=user, preference=bool(user), seed=int(seed))


def describe_runs(specs: Sequence[RunSpec], most: int = 4) -> str:
    """A group of runs in words: how many, whose (the discriminator-only runs as "without
    preference"), which numerals and seeds; long lists are cut after ``most`` names."""
    def listed(values) -> str:
        values = list(dict.fromkeys(values))
        return ", ".join(map(str, values[:most])) + (f" +{len(values) - most} more" if len(values) > most else "")

    users = [s.user for s in specs if s.preference] + (["without preference"] if any(not s.preference for s in specs)
                                                       else [])
    return (f"{len(specs)} runs (users {listed(users)}; numerals {listed(sorted({s.numeral for s in specs}))}; "
            f"seeds {listed(sorted({s.seed for s in specs}))})")

"""What a training of Algorithm 2 will ask of the machine, estimated before it starts, so that a
setting it cannot meet (``--hitl-N 100000000``, ``--hitl-T 99999999999999999999``) is refused in
one line naming the estimate instead of ending in the kernel's out-of-memory kill or running
until killed.

The estimates scale the default study's measured cost (``results/ten_users.md``: a 110-run group
at ``N=64`` peaks at 2.9 GB of memory; training costs about 1.2e-4 CPU seconds per run, numeral
written and iteration on an AMD EPYC) with the group's runs, ``N`` and ``T``; they are meant to
catch settings orders of magnitude beyond the machine, not to tell 20 GB from 30.
"""
from __future__ import annotations

import os

from sim.config import ConfigError

BYTES_PER_IMAGE = 4.1e5  # peak memory per numeral written per iteration in a group (all of it, upper bound)
BASE_BYTES = 6e8  # the process: torch, the data, the judges
CPU_SECONDS_PER_IMAGE = 1.2e-4  # training CPU seconds per run, numeral written and iteration
MOST_CPU_SECONDS = 30 * 24 * 3600.0  # a training longer than a month of CPU is refused: say so with T


def machine_memory() -> int:
    """The machine's physical memory in bytes."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - no sysconf: no memory bound
        return 1 << 62


def _gb(n: float) -> str:
    return f"{n / 1e9:,.1f} GB"


def check_budget(runs: int, cfg, at_once: int = 1, what: str = "the training") -> None:
    """Refuse (``ConfigError``) a training of ``runs`` runs per group (``at_once`` groups side by
    side) whose memory estimate exceeds the machine's or whose CPU estimate exceeds a month."""
    images = runs * cfg.N
    memory = at_once * (BASE_BYTES + BYTES_PER_IMAGE * images)
    have = machine_memory()
    if memory > have:
        raise ConfigError(f"{what} would need about {_gb(memory)} of memory ({at_once} group(s) of {runs} runs x "
                          f"N={cfg.N} numerals per iteration) and this machine has {_gb(have)}: lower --hitl-N, "
                          "the runs per group (more --groups) or the workers")
    seconds = CPU_SECONDS_PER_IMAGE * images * cfg.T
    if seconds > MOST_CPU_SECONDS:
        raise ConfigError(f"{what} would take about {seconds / 86400:,.0f} days of CPU ({runs} runs x N={cfg.N} x "
                          f"T={cfg.T} iterations); more than {MOST_CPU_SECONDS / 86400:.0f} days is refused: "
                          "lower --hitl-T or --hitl-N")

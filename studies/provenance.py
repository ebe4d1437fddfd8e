"""Where a study's numbers come from: the stamp a finished study leaves beside its findings
(``stamp.json``: commit, CPU, date, command, wall time, CPU seconds), and what a study tells
``studies.results`` about its page (:class:`Study`)."""
from __future__ import annotations

import datetime
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from sim.machine import cpu_model

ROOT = Path(__file__).resolve().parent.parent
STAMP = "stamp.json"


def commit_of(root: Path = ROOT) -> str:
    """The checkout's commit, with ``+changes`` when its tracked files differ from it."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


class Stopwatch:
    """Wall time and CPU seconds from its start: this process's and its finished children's."""

    def __init__(self):
        self.wall, self.cpu = time.time(), self._cpu()

    @staticmethod
    def _cpu() -> float:
        own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    def stamp(self, command: str) -> dict:
        """What :func:`write_stamp` records."""
        return {"commit": commit_of(), "cpu": cpu_model(), "cores": os.cpu_count(),
                "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
                "command": command, "wall_seconds": round(time.time() - self.wall, 1),
                "cpu_seconds": round(self._cpu() - self.cpu, 1)}


def write_stamp(out: Path, watch: Stopwatch, command: str) -> dict:
    """``OUT/stamp.json``: where a study's findings come from (read by ``record``)."""
    stamp = watch.stamp(command)
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / STAMP).write_text(json.dumps(stamp, indent=1) + "\n")
    return stamp


def command_line(prog: str, argv: list[str] | None) -> str:
    return " ".join([prog, *(sys.argv[1:] if argv is None else argv)])


@dataclass(frozen=True)
class Study:
    """A study whose findings ``results/`` holds: how its page and blocks are made, and what
    ``record`` takes from its folder besides ``findings.json``."""

    name: str
    title: str
    page: Callable[[dict], str]  # data -> the page's body (markdown, after the title and stamp)
    blocks: Callable[[dict], dict[str, str]]  # data -> {block key: markdown}
    extra: Callable[[Path], dict] = lambda run: {}  # the study folder -> more data beside the findings
    figure: str = ""  # a PNG of the study folder copied to results/figures/NAME.png
    findings_file: str = "findings.json"  # what the study writes its findings into

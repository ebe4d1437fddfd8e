"""What a study cost the machine: CPU seconds (from its groups' ``hitl.clock`` parts and this
process's clock), peak memory (resident set size, per process) and disk (its output folder).

Peak memory is each process's own high-water mark (``getrusage``'s ``ru_maxrss``): a training
group records its worker's at its end (``result.json``), the study records its own.  The
workers run at once, so the machine held up to the sum of the peaks of the workers running
together; :func:`memory_summary` reports the largest worker's peak and that bound.
"""
from __future__ import annotations

import os
import resource
import sys
from pathlib import Path


def peak_rss_bytes() -> int:
    """This process's peak resident set size in bytes (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


def disk_bytes(path: str | Path) -> int:
    """Bytes of the files under ``path`` (their sizes; links not followed)."""
    total = 0
    for root, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:  # removed while walking (a temp file)
                pass
    return total


def human_bytes(n: float) -> str:
    """``3.8e9`` -> ``"3.80 GB"``, ``5.47e8`` -> ``"547 MB"``, ``2e4`` -> ``"20 kB"`` (powers of 1000)."""
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.2f} {unit}" if unit == "GB" else f"{n / size:.0f} {unit}"
    return f"{int(n)} B"


# the cost's part outside Algorithm 2 (``groups_besides_training``), in words
GROUPS_BESIDES = "the groups' final samples, H's agreement and setup"


def training_cpu_seconds(parts: dict[str, float]) -> float:
    """CPU seconds of training from its parts (``hitl.clock``): the parts of Algorithm 2, without
    the preference round's own parts (``"preference: ..."``), which its ``"preference"`` holds."""
    return sum(v for k, v in parts.items() if not k.startswith("preference: "))


def memory_summary(worker_peaks: list[int], workers: int, study_peak: int) -> dict:
    """Peak memory: the largest training worker's, a bound for the workers at once (the
    ``workers`` largest peaks added) and the study process's (evaluation and report)."""
    peaks = sorted((p for p in worker_peaks if p), reverse=True)
    return {"training_worker_peak_bytes": peaks[0] if peaks else 0,
            "training_at_once_bound_bytes": sum(peaks[:max(workers, 1)]),
            "study_process_peak_bytes": int(study_peak)}


def disk_summary(out: Path) -> dict:
    """The study folder's size and that of its ``work/`` (checkpoints, curves, raw writing)."""
    return {"study_folder_bytes": disk_bytes(out), "work_bytes": disk_bytes(out / "work")}


# the parts of Algorithm 2 (``hitl.clock``) in words
PART_NAMES = {"preference: fit": "H's training", "preference: gather": "the users' answers and the log",
              "preference: select": "pair selection", "preference": "preference rounds", "discriminator": "D",
              "reward": "reward", "collect": "collection", "generator": "G"}


def named_parts(parts: dict[str, float]) -> list[tuple[str, float]]:
    """Training's CPU seconds by part in words, largest first: the preference round by its own
    parts where they were recorded (they add up to it), each other part of Algorithm 2 as is."""
    own = {k: v for k, v in parts.items() if k.startswith("preference: ")}
    shown = {k: v for k, v in parts.items() if not k.startswith("preference: ") and not (k == "preference" and own)}
    shown.update(own)
    return sorted(((PART_NAMES.get(k, k), v) for k, v in shown.items()), key=lambda kv: -kv[1])

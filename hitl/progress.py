"""Where a training process stands, for whoever watches it from another process, and how long it
has left.

A training process writes a small JSON record (:class:`ProgressRecord`, ``progress.json`` in
its folder, atomically every few iterations); a watcher reads it (:func:`read_record`) and
estimates the time left (:func:`seconds_left`).  The estimate counts two kinds of iteration at
their own measured cost: an iteration i <= H trains D and G only, one with i > H also scores
the writing with H (eq. 12) and, every S iterations, runs a preference round (Algorithm 1), so
it costs more; a rate averaged over all iterations so far runs short once the late iterations
begin.  Until S late iterations are measured their cost is the early cost times
:data:`LATE_COST_PRIOR`.  The record is written from wall-clock time between iterations; it
reads nothing of the learning, so it changes no number.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hitl.runs import RunSpec, describe_runs

RECORD = "progress.json"
# cost of an iteration i > H over one i <= H before S late iterations are measured: 976 / 628 ms,
# measured on one training group of 110 runs at the default settings (shared/DESIGN.md)
LATE_COST_PRIOR = 1.55


def early_iterations(T: int, H: int, start: int = 0) -> int:
    """Iterations i in ``[start, T)`` with i <= H (D and G only)."""
    return max(0, min(T, H + 1) - max(start, 0))


@dataclass
class Costs:
    """Measured wall seconds per iteration, early (i <= H) and late (i > H)."""

    early_seconds: float = 0.0
    early_done: int = 0
    late_seconds: float = 0.0
    late_done: int = 0

    def add(self, i: int, H: int, seconds: float) -> None:
        if i <= H:
            self.early_seconds += seconds
            self.early_done += 1
        else:
            self.late_seconds += seconds
            self.late_done += 1

    def per_iteration(self, S: int) -> tuple[float | None, float | None]:
        """(early, late) seconds per iteration: measured where measured (late: after at least
        S late iterations, one preference round), else from the other (:data:`LATE_COST_PRIOR`);
        ``(None, None)`` before anything is measured."""
        early = self.early_seconds / self.early_done if self.early_done else None
        late = self.late_seconds / self.late_done if self.late_done >= max(S, 1) else None
        if early is None and late is None and self.late_done:
            late = self.late_seconds / self.late_done
        if late is None and early is not None:
            late = early * LATE_COST_PRIOR
        if early is None and late is not None:
            early = late / LATE_COST_PRIOR
        return early, late


def seconds_left(T: int, H: int, iteration: int, early: float | None, late: float | None) -> float | None:
    """Wall seconds to finish iterations ``[iteration, T)`` at the given costs per iteration."""
    if early is None or late is None:
        return None
    n_early = early_iterations(T, H, iteration)
    return n_early * early + (T - max(iteration, 0) - n_early) * late


@dataclass
class Record:
    """What :class:`ProgressRecord` writes (and :func:`read_record` returns)."""

    name: str  # the group, e.g. "group 1 of 2"
    runs: str  # the runs in words (hitl.train.describe_runs)
    T: int
    H: int
    S: int
    R: int  # runs trained together
    start: int  # the iteration this process started from (a resumed run starts at its checkpoint)
    iteration: int  # iterations done
    pid: int = field(default_factory=os.getpid)
    stage: str = "training"  # "training", then "sampling" (its final writing), then "finished"
    costs: Costs = field(default_factory=Costs)
    d_fake: float = float("nan")
    alpha: float = 0.0
    time: float = field(default_factory=time.time)
    # one mark per multiple of the watcher's line interval: {"iteration", "time", "d_fake", "alpha"},
    # so a watcher that reads less often than the marks come still prints each of them
    marks: list = field(default_factory=list)


class ProgressRecord:
    """``algo.train(on_iteration=record)`` keeps ``path`` current: every ``every`` iterations,
    at every multiple of ``line_every`` (each also kept as a mark, so a watcher printing a line
    every ``line_every`` iterations prints each of them) and at the last iteration."""

    def __init__(self, path: str | Path, name: str, specs: list[RunSpec], T: int, H: int, S: int, start: int,
                 every: int = 10, line_every: int = 50):
        self.path, self.every, self.line_every = Path(path), max(int(every), 1), max(int(line_every), 1)
        self.record = Record(name, describe_runs(specs), T, H, S, len(specs), start, start)
        self._last = time.perf_counter()
        self.write()

    def write(self) -> None:
        from sim.files import write_atomic

        self.record.time = time.time()
        write_atomic(self.path, json.dumps(asdict(self.record)).encode())

    def __call__(self, algo, i: int) -> None:
        now = time.perf_counter()
        rec = self.record
        if i > rec.start:  # the first iteration of a process also builds the collector: not a measure
            rec.costs.add(i, rec.H, now - self._last)
        self._last = now
        rec.iteration = i + 1
        m = algo.history[-1]
        rec.d_fake, rec.alpha = float(m["d_fake"]), float(m["alpha"])
        if rec.iteration % self.line_every == 0:
            rec.marks.append({"iteration": rec.iteration, "time": time.time(), "d_fake": rec.d_fake, "alpha": rec.alpha})
        if rec.iteration % self.every == 0 or rec.iteration % self.line_every == 0 or rec.iteration == rec.T:
            self.write()

    def stage(self, stage: str) -> None:
        self.record.stage = stage
        self.write()


def read_record(path: str | Path) -> Record | None:
    """The record at ``path``, or None where there is none yet (or it cannot be read)."""
    try:
        data = json.loads(Path(path).read_text())
        costs = Costs(**data.pop("costs"))
        return Record(**data, costs=costs)
    except (OSError, ValueError, TypeError, KeyError):
        return None

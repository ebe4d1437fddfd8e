"""Where a training process stands, for whoever watches it from another process, and how long it
has left.

A training process writes a small JSON record (:class:`ProgressRecord`, ``progress.json`` in
its folder, atomically every few iterations); a watcher reads it (:func:`read_record`) and
estimates the time left (:func:`seconds_left`).  The estimate counts two kinds of iteration at
their own measured cost: an iteration i <= H trains D and G only, one with i > H also scores
the writing with H (eq. 12) and, every S iterations, runs a preference round (Algorithm 1), so
it costs more; a rate averaged over all iterations so far runs short once the late iterations
begin.  Until S late iterations are measured, their cost is the early cost times a ratio: the one
measured by a group of the same settings on this CPU before (:class:`CostBook`, kept in the
user's cache), else :data:`LATE_COST_PRIOR`, a guess, and the watcher says which.  The record is
written from wall-clock time between iterations; it reads nothing of the learning, so it changes
no number.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hitl.runs import RunSpec, describe_runs

RECORD = "progress.json"
# cost of an iteration i > H over one i <= H where no group of the same settings was measured
# before: a guess, the mean over a default study's 110-run groups on an idle 2-core AMD EPYC
# (2.25 s against 0.89 s); the late cost grows over the late phase, so the recent rounds decide
# once measured (RECENT)
LATE_COST_PRIOR = 2.5
COST_BOOK = "iteration_costs.json"
GUESS, RECORDED, MEASURED = "a guess", "as recorded for these settings", "measured"
RECENT = 50  # late iterations the late cost is the mean of (whole rounds of S)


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
    ratio: float = LATE_COST_PRIOR  # late over early until the late cost is measured
    ratio_source: str = GUESS  # GUESS (the prior) or RECORDED (CostBook)
    # the last RECENT late iterations' seconds: a late iteration's cost grows as answers and the
    # ensemble's pool of writing grow, so the time left reads the recent ones, not the mean
    recent_late: list = field(default_factory=list)

    def add(self, i: int, H: int, seconds: float) -> None:
        if i <= H:
            self.early_seconds += seconds
            self.early_done += 1
        else:
            self.late_seconds += seconds
            self.late_done += 1
            self.recent_late = [*self.recent_late[-(RECENT - 1):], seconds]

    def per_iteration(self, S: int) -> tuple[float | None, float | None]:
        """(early, late) seconds per iteration: measured where measured (late: after at least
        S late iterations, one preference round), else from the other through :attr:`ratio`;
        ``(None, None)`` before anything is measured."""
        early = self.early_seconds / self.early_done if self.early_done else None
        late = None
        if self.late_done >= max(S, 1):  # whole rounds of the recent ones (a round's iteration costs most)
            whole = self.recent_late[len(self.recent_late) % max(S, 1):] or self.recent_late
            late = sum(whole) / len(whole) if whole else self.late_seconds / self.late_done
        if early is None and late is None and self.late_done:
            late = self.late_seconds / self.late_done
        if late is None and early is not None:
            late = early * self.ratio
        if early is None and late is not None:
            early = late / self.ratio
        return early, late

    def late_source(self, S: int) -> str:
        """Where the late cost comes from: MEASURED, RECORDED or GUESS."""
        return MEASURED if self.late_done >= max(S, 1) else self.ratio_source


class CostBook:
    """Late-over-early iteration costs measured by finished training groups, by their settings
    and CPU (``WRITING_LAB_CACHE/iteration_costs.json``): the next group of the same settings
    estimates its late iterations from them instead of from a guess.  Read and written under a
    lock; an unreadable book is an empty one (it only ever informs an estimate)."""

    def __init__(self, path: str | Path | None = None):
        if path is None:
            from sim.classifier import cache_dir

            path = cache_dir() / COST_BOOK
        self.path = Path(path)

    def _read(self) -> dict:
        try:
            data = json.loads(self.path.read_text())
            return data if isinstance(data, dict) else {}
        except (OSError, ValueError):
            return {}

    def ratio(self, key: str) -> float | None:
        entry = self._read().get(key)
        try:
            r = float(entry["late_over_early"])
        except (TypeError, KeyError, ValueError):
            return None
        return r if r > 0 and r == r and r != float("inf") else None

    def record(self, key: str, costs: Costs, S: int) -> bool:
        """Keep ``costs``' measured ratio under ``key`` (False where the late cost is not measured)."""
        if costs.late_source(S) != MEASURED or not costs.early_done or not costs.early_seconds:
            return False
        # the late phase's mean (what its whole costs), not its recent cost
        early, late = costs.early_seconds / costs.early_done, costs.late_seconds / costs.late_done
        from sim.files import Lock, write_atomic

        self.path.parent.mkdir(parents=True, exist_ok=True)
        with Lock(self.path.with_suffix(".lock"), "a training group", subject="the cost book", wait=True):
            data = self._read()
            data[key] = {"late_over_early": late / early, "early_seconds": early, "late_seconds": late}
            write_atomic(self.path, json.dumps(data, indent=1, sort_keys=True).encode())
        return True


def cost_key(runs: int, settings: dict) -> str:
    """What a group's iteration costs depend on: its number of runs, the learner's settings that
    change the work per iteration (not T, H or the seed) and the CPU."""
    from sim.machine import cpu_model

    keep = {k: v for k, v in sorted(settings.items()) if k not in ("T", "H", "seed", "checkpoint_every")}
    return f"{cpu_model()} | runs {runs} | {json.dumps(keep, sort_keys=True, default=str)}"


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
    every ``line_every`` iterations prints each of them) and at the last iteration.  With a
    ``book`` and ``key`` (:func:`cost_key`), the late cost is estimated from the book's ratio
    for those settings until it is measured, and the measured ratio is kept there once the group
    has trained (:meth:`stage`)."""

    def __init__(self, path: str | Path, name: str, specs: list[RunSpec], T: int, H: int, S: int, start: int,
                 every: int = 10, line_every: int = 50, book: CostBook | None = None, key: str = ""):
        self.path, self.every, self.line_every = Path(path), max(int(every), 1), max(int(line_every), 1)
        self.record = Record(name, describe_runs(specs), T, H, S, len(specs), start, start)
        self.book, self.key = book, key
        recorded = book.ratio(key) if book is not None else None
        if recorded is not None:
            self.record.costs.ratio, self.record.costs.ratio_source = recorded, RECORDED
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
            rec.marks.append({"iteration": rec.iteration, "time": time.time(), "d_fake": rec.d_fake,
                              "alpha": rec.alpha})
        if rec.iteration % self.every == 0 or rec.iteration % self.line_every == 0 or rec.iteration == rec.T:
            self.write()

    def stage(self, stage: str) -> None:
        self.record.stage = stage
        if stage != "training" and self.book is not None:
            self.book.record(self.key, self.record.costs, self.record.S)
        self.write()


def read_record(path: str | Path) -> Record | None:
    """The record at ``path``, or None where there is none yet (or it cannot be read)."""
    try:
        data = json.loads(Path(path).read_text())
        costs = Costs(**data.pop("costs"))
        return Record(**data, costs=costs)
    except (OSError, ValueError, TypeError, KeyError):
        return None

"""What the study shows while it trains: a line per training group that names it (its runs' users,
numerals and seeds, and the worker process that trains it) and one line for the whole study,
with an estimate of the time left from the iterations' measured costs.

The groups train in other processes (or Ray tasks); each keeps a progress record
(``hitl.progress``) that :class:`StudyMonitor` reads from the study's process once a second, so
nothing crosses between processes but a small file, and showing progress changes no number.
On a terminal the lines are tqdm bars redrawn in place; without one (a log file, CI) they are
timestamped lines, one per group every ``every`` iterations (``--progress-every``), and one
when a group starts or finishes.

The time left (:func:`training_eta`): each group's remaining iterations at its own measured
costs, early (i <= H) and late (i > H) apart (``hitl.progress.Costs``; the late cost, until
measured, from the ratio recorded by a group of the same settings on this CPU, else a guess,
which the line says); a group not yet started at the mean cost per run and iteration of those
measured, times its runs; the groups then placed on the workers in order, each on the first to
come free, as the process pool does.
"""
from __future__ import annotations

import heapq
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

from hitl.progress import GUESS, MEASURED, RECORD, Costs, Record, read_record, seconds_left
from sim.progress import duration, stamp_line
from studies.ten_users.plan import RESULT, GroupJob

POLL_SECONDS = 1.0


def pooled_costs(records: list[Record]) -> tuple[float | None, float | None]:
    """Mean (early, late) seconds per run and iteration over the records' measurements."""
    total = Costs(early_seconds=sum(r.costs.early_seconds / r.R for r in records),
                  early_done=sum(r.costs.early_done for r in records),
                  late_seconds=sum(r.costs.late_seconds / r.R for r in records),
                  late_done=sum(r.costs.late_done for r in records))
    return total.per_iteration(max((r.S for r in records), default=1))


def training_eta(jobs: list[GroupJob], records: dict[int, Record | None], finished: set[int],
                 workers: int, now: float | None = None) -> float | None:
    """Seconds until every group has trained (None until some iteration is measured).

    ``records[k]``: group k's current record (None: not started); ``finished``: the groups
    whose result is written; ``workers``: how many groups train at once."""
    now = time.time() if now is None else now
    live = {k: r for k, r in records.items() if r is not None and k not in finished}
    early, late = pooled_costs(list(live.values()))
    if early is None:
        return None
    running, pending = [], []
    for k, job in enumerate(jobs):
        if k in finished:
            continue
        cfg, rec = job.hitl, live.get(k)
        if rec is None:
            pending.append(len(job.specs) * seconds_left(cfg.T, cfg.H, 0, early, late))
            continue
        own_e, own_l = rec.costs.per_iteration(rec.S)
        own_e = own_e if own_e is not None else early * rec.R
        own_l = own_l if own_l is not None else late * rec.R
        left = seconds_left(rec.T, rec.H, rec.iteration, own_e, own_l)
        since = max(0.0, now - rec.time) if rec.stage == "training" else 0.0  # time passed since it wrote
        running.append(max(left - since, 0.0))
    slots = sorted(running)[:max(workers, 1)]
    slots += [0.0] * (max(workers, 1) - len(slots))
    heapq.heapify(slots)
    finish = max(slots)
    for cost in pending:  # each on the first worker to come free
        t = heapq.heappop(slots) + cost
        finish = max(finish, t)
        heapq.heappush(slots, t)
    return finish


class StudyMonitor:
    """``with StudyMonitor(jobs, workers, mode): run_training(...)`` shows the training's
    progress (``mode``: ``"bar"``, ``"lines"`` or ``"quiet"``, see ``sim.progress``)."""

    def __init__(self, jobs: list[GroupJob], workers: int, mode: str, every: int = 50,
                 stream: TextIO | None = None, poll: float = POLL_SECONDS):
        self.jobs, self.workers, self.mode = list(jobs), max(int(workers), 1), mode
        self.every, self.poll = max(int(every), 1), poll
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.time()
        self.records: dict[int, Record | None] = {k: None for k in range(len(self.jobs))}
        self.finished: set[int] = set()
        self.already: set[int] = {k for k, j in enumerate(self.jobs) if (Path(j.dir) / RESULT).exists()}
        self.worker_of: dict[int, int] = {}  # pid -> worker number, in order of first sight
        self.printed: dict[int, tuple] = {}
        self.bars, self.total_bar = {}, None
        self._stop = threading.Event()
        self._thread = None
        self.total = sum(j.hitl.T for j in self.jobs)

    # -- the display ------------------------------------------------------------------------
    def _label(self, k: int) -> str:
        rec, job = self.records.get(k), self.jobs[k]
        where = f", worker {self.worker_of[rec.pid]}" if rec is not None and rec.pid in self.worker_of else ""
        return f"{job.name}{where}"

    def _runs(self, k: int) -> str:
        from hitl.runs import describe_runs

        return describe_runs(list(self.jobs[k].specs))

    def done_iterations(self) -> int:
        done = 0
        for k, job in enumerate(self.jobs):
            rec = self.records.get(k)
            done += job.hitl.T if k in self.finished or k in self.already else (rec.iteration if rec else 0)
        return done

    def guessing(self) -> bool:
        """Whether the time left still rests on the guessed late cost: a group with late
        iterations ahead whose late cost is neither measured nor recorded for its settings."""
        for k in range(len(self.jobs)):
            rec = self.records.get(k)
            if k in self.finished or k in self.already or (rec is not None and rec.iteration >= rec.T):
                continue
            if rec is None or rec.costs.late_source(rec.S) == GUESS:
                return True
        return False

    def eta_text(self) -> str:
        eta = training_eta(self.jobs, self.records, self.finished | self.already, self.workers)
        if eta is None:
            return "time left: measuring"
        end = time.strftime("%H:%M", time.localtime(time.time() + eta))
        guess = ", a guess until the first preference rounds are measured" if self.guessing() else ""
        return f"time left {duration(eta)} (about {end}{guess})"

    def start(self) -> "StudyMonitor":
        if self.mode == "quiet":
            return self
        groups = len(self.jobs)
        head = (f"training {groups} group{'s' * (groups != 1)} on {min(self.workers, groups)} "
                f"worker{'s' * (min(self.workers, groups) != 1)}")
        if self.mode == "bar":
            from tqdm import tqdm

            fmt = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}] {postfix}"
            self.total_bar = tqdm(total=self.total, desc=f"study: {head}", unit="it", position=0, file=self.stream,
                                  bar_format=fmt, dynamic_ncols=True)
            for k in range(groups):
                self.bars[k] = tqdm(total=self.jobs[k].hitl.T, desc=f"{self._label(k)}: {self._runs(k)}",
                                    position=k + 1, file=self.stream, bar_format=fmt, dynamic_ncols=True)
        else:
            stamp_line(f"study: {head}, {self.total} iterations in all", self.stream)
            for k in range(groups):
                state = "trained before" if k in self.already else "waiting"
                stamp_line(f"{self.jobs[k].name}: {self._runs(k)} ({state})", self.stream)
        self._thread = threading.Thread(target=self._run, name="study progress", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.poll):
            self.update()

    def update(self) -> None:
        """Read the records and redraw (or print the lines that are due)."""
        for k, job in enumerate(self.jobs):
            rec = read_record(Path(job.dir) / RECORD)
            if rec is not None and rec.time < self.t0 - 1.0:
                rec = None  # a record of an earlier session: this one has not reached the group yet
            self.records[k] = rec
            if rec is not None:
                self.worker_of.setdefault(rec.pid, len(self.worker_of) + 1)
                if rec.stage == "finished":
                    self.finished.add(k)
        if self.mode == "bar":
            self._draw()
        elif self.mode == "lines":
            self._lines()

    @staticmethod
    def _cost_text(rec: Record) -> str:
        early, late = rec.costs.per_iteration(rec.S)
        if early is None:
            return "cost per iteration: measuring"
        source = rec.costs.late_source(rec.S)
        return f"{early:.2f} s per iteration up to H={rec.H}, {late:.2f} s after" + (
            "" if source == MEASURED else f" ({source})")

    def _group_text(self, rec: Record) -> str:
        if rec.iteration == rec.start:
            return f"started at iteration {rec.start}"
        return f"D(fake) {rec.d_fake:.2f}, alpha {rec.alpha:.2f}, {self._cost_text(rec)}"

    def _draw(self) -> None:
        for k, bar in self.bars.items():
            rec = self.records[k]
            if k in self.already:
                bar.n = self.jobs[k].hitl.T
                bar.set_postfix_str("trained before", refresh=False)
            elif rec is not None:
                bar.set_description_str(f"{self._label(k)}: {self._runs(k)}", refresh=False)
                bar.n = rec.iteration
                stage = "" if rec.stage == "training" else f"{rec.stage}, "
                bar.set_postfix_str(stage + self._group_text(rec), refresh=False)
            bar.refresh()
        self.total_bar.n = self.done_iterations()
        self.total_bar.set_postfix_str(self.eta_text(), refresh=False)
        self.total_bar.refresh()

    def _lines(self) -> None:
        for k in range(len(self.jobs)):
            rec = self.records[k]
            if rec is None or k in self.already:
                continue
            last_stage, last_mark = self.printed.get(k, (None, -1))
            if last_stage is None:
                stamp_line(f"{self._label(k)}: started at iteration {rec.start} of {rec.T}", self.stream, rec.time
                           if rec.iteration == rec.start else None)
            study = (f"; study {self.done_iterations()}/{self.total} iterations, {self.eta_text()}"
                     if len(self.finished | self.already) < len(self.jobs) else "")
            for mark in rec.marks:  # a line per multiple of `every`, stamped when the worker reached it
                if mark["iteration"] > last_mark:
                    stamp_line(f"{self._label(k)}: iteration {mark['iteration']}/{rec.T}; D(fake) "
                               f"{mark['d_fake']:.2f}, alpha {mark['alpha']:.2f}, {self._cost_text(rec)}{study}",
                               self.stream, mark["time"])
                    last_mark = mark["iteration"]
            if rec.stage != "training" and rec.stage != last_stage:
                what = {"sampling": "trained; writing its samples", "finished": "finished"}[rec.stage]
                stamp_line(f"{self._label(k)}: {what}; {self._cost_text(rec)}{study}", self.stream)
            self.printed[k] = (rec.stage, last_mark)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
            self.update()
        if self.total_bar is not None:
            for bar in self.bars.values():
                bar.close()
            self.total_bar.close()
            self.total_bar = None
        if self.mode == "lines":
            stamp_line(f"study: training done in {duration(time.time() - self.t0)}", self.stream)

    def __enter__(self) -> "StudyMonitor":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

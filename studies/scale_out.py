"""Scale out: the training groups of a study as Ray tasks (``python -m studies.ten_users --ray ADDRESS``).

Each job (one group of runs, a ``studies.ten_users.plan.GroupJob``; see ``studies.ten_users.train``) becomes
one Ray task of one CPU; Ray places the tasks on the machines of the cluster.  Nothing assumes a shared filesystem:

* the driver sends each task what it needs from its own disk — the group's checkpoint (a group
  interrupted in an earlier local session resumes from it), the comparison-log rows of the
  group's runs (answers already given are not asked again) and the panel file, if any;
* the task trains the group in a scratch folder of the worker machine with a comparison log
  of its own, and returns the group folder's files and that log;
* the driver writes the files into the group folder and merges the log's rows into the study's
  ``comparisons.sqlite`` (:meth:`hitl.log.ComparisonLog.merge`) as each task finishes, the
  group's ``result.json`` last: a group with a ``result.json`` is complete, and a study started
  again skips it, with or without Ray.

Where each group ran is written beside its results (``ray_task.json``); the workers' output
reaches the driver through Ray's log forwarding.  The numbers do not depend on where a group
ran: a group's training is a function of its runs and seeds alone (``tests/test_scale_out.py``
holds a study through Ray equal to the local one).

What comes back from a task is not trusted blindly: every returned file name must be a plain
name inside the group's folder (:func:`inside`; ``/x``, ``../x`` or ``.lock`` are refused), and
only the answers of the group's own runs are merged, from a log whose hash chain verifies.  The
cluster itself must be trusted (``hitl.distributed``: ``--ray local`` listens on 127.0.0.1
alone, with Ray's token authentication; a cluster address must be a private-network one).

Every machine needs the project installed as on the driver (``pip install -e '.[ray]'`` in the
same Python 3.11 environment).  Start a cluster with ``ray start --head`` on one machine and
``ray start --address=HEAD:6379`` on the others, then pass ``--ray HEAD:6379`` (or ``--ray auto``
on a cluster machine); ``--ray local`` starts a cluster on this machine alone, one CPU per core.
"""
from __future__ import annotations

import json
import os
import platform
import re
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

from hitl.distributed import connect, disconnect, require_ray
from hitl.log import ComparisonLog
from sim.errors import UserError
from sim.files import private_dir, write_atomic
from studies.ten_users.plan import LOG, RESULT, GroupJob  # RESULT is written last: it marks a finished group

_FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")  # a group folder's files: checkpoint.pt, result.json ...


class UntrustedResult(UserError, RuntimeError):
    """A Ray task returned something the driver will not write (a path outside its folder)."""


def inside(folder: Path, name) -> Path:
    """``folder / name`` for a plain file name (no folder, no leading dot, no ``..``), else
    :class:`UntrustedResult`: a task's returned names never reach outside the group's folder."""
    if not isinstance(name, str) or _FILE_NAME.fullmatch(name) is None:
        raise UntrustedResult(f"a Ray task returned the file name {name!r} for {folder}: not a plain file name "
                              "inside the group's folder; refused")
    path = folder / name
    if path.resolve().parent != folder.resolve():
        raise UntrustedResult(f"a Ray task returned {name!r}, which leads outside {folder}; refused")
    return path


def _shipment(job: GroupJob) -> dict:
    """What the task needs from the driver's disk, as bytes."""
    gdir = Path(job.dir)
    files = {}
    ckpt = gdir / "checkpoint.pt"
    if ckpt.exists():
        files[ckpt.name] = ckpt.read_bytes()
    log_rows, answers = None, 0
    if Path(job.log).exists():
        with tempfile.TemporaryDirectory() as tmp:
            part = Path(tmp) / "part.sqlite"
            with ComparisonLog(part) as mine:
                answers = mine.merge(job.log, runs=job.runs)
            if answers:
                log_rows = part.read_bytes()
    panel = None
    if job.panel:
        p = Path(job.panel)
        panel = (p.name, p.read_bytes())
    return {"files": files, "log": log_rows, "answers": answers, "panel": panel}


def _run_job(fn: Callable[[GroupJob], str], job: GroupJob, shipment: dict) -> dict:
    """On the worker: train the group in a scratch folder; return its files and its log."""
    t0 = time.time()
    scratch = Path(tempfile.mkdtemp(prefix="writing-lab-group-"))
    try:
        gdir = scratch / "group"
        gdir.mkdir()
        for name, data in shipment["files"].items():
            inside(gdir, name).write_bytes(data)
        log = scratch / LOG
        if shipment["log"] is not None:
            log.write_bytes(shipment["log"])
        local = replace(job, dir=str(gdir), log=str(log))
        if shipment["panel"] is not None:
            name, data = shipment["panel"]
            panel = scratch / ("panel.json" if name.lower().endswith(".json") else "panel.toml")  # its format
            panel.write_bytes(data)
            local = replace(local, panel=str(panel))
        fn(local)
        packed = scratch / "packed.sqlite"  # one self-contained file (no WAL beside it)
        with ComparisonLog(packed) as out:
            if log.exists():
                out.merge(log)
        return {"files": {p.name: p.read_bytes() for p in gdir.iterdir() if p.is_file()},
                "log": packed.read_bytes(),
                "where": {"node": platform.node(), "pid": os.getpid(), "seconds": time.time() - t0,
                          "resumed_from": sorted(shipment["files"]), "answers_sent": shipment["answers"]}}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _receive(job: GroupJob, payload) -> None:
    """On the driver: merge the task's answers of the group's runs, then write the group folder
    (``result.json`` last), every returned name checked (:func:`inside`)."""
    gdir = private_dir(job.dir)
    files = payload.get("files") if isinstance(payload, dict) else None
    if not isinstance(files, dict) or not isinstance(payload.get("log"), bytes) or not all(
            isinstance(v, bytes) for v in files.values()):
        raise UntrustedResult(f"the Ray task of {gdir} returned something other than files and a log; refused")
    targets = {name: inside(gdir, name) for name in files}
    if RESULT not in files:
        raise UntrustedResult(f"the Ray task of {gdir} returned no {RESULT}; files: {sorted(files)}")
    with tempfile.TemporaryDirectory() as tmp:
        part = Path(tmp) / "worker.sqlite"
        part.write_bytes(payload["log"])
        with ComparisonLog(job.log, settings=json.loads(job.log_settings)) as log:
            added = log.merge(part, runs=job.runs)  # verified first; only this group's runs
    for name in [n for n in files if n != RESULT] + [RESULT]:
        write_atomic(targets[name], files[name], private=name == "checkpoint.pt")
    where = dict(payload.get("where") or {}, answers_merged=added)
    write_atomic(gdir / "ray_task.json", json.dumps(where, indent=1, default=str).encode())


def run_jobs_on_ray(fn: Callable[[GroupJob], str], jobs: list[GroupJob], address: str) -> list[str]:
    """Run ``fn(job)`` for every job as a Ray task (one CPU each) and gather each job's group
    folder onto this machine; returns the folders in the order of ``jobs``.

    ``fn`` is ``studies.ten_users.train.train_group``: it trains ``job.specs`` into ``job.dir``
    with the comparison log ``job.log``.  ``address``: ``"local"`` or a cluster's address
    (:func:`hitl.distributed.connect`); a process already connected to Ray keeps its
    connection.  Jobs whose folder already holds a ``result.json`` are not run again."""
    ray = require_ray()
    todo = [j for j in jobs if not (Path(j.dir) / RESULT).exists()]
    if todo:
        owns = connect(address)
        try:
            task = ray.remote(num_cpus=1)(_run_job)
            pending = {task.remote(fn, job, _shipment(job)): job for job in todo}
            try:
                while pending:
                    done, _ = ray.wait(list(pending), num_returns=1)
                    job = pending.pop(done[0])
                    _receive(job, ray.get(done[0]))
            finally:
                for ref in pending:  # a task failed (or Ctrl-C): stop the others
                    ray.cancel(ref, force=True)
        finally:
            if owns:
                disconnect()
    return [str(j.dir) for j in jobs]

"""Arm collection at scale: TorchRL's Ray collector feeding Algorithm 2 from arm workers.

One pybullet arm writes about a thousand numerals a second on one core; a stack of a hundred
runs needs 6,400 numerals per iteration.  :class:`RayArmAlgorithm2` is :class:`~hitl.train.Algorithm2`
with lines 2-3 (collection) done by a :class:`torchrl.collectors.distributed.RayCollector` of
``num_workers`` arm workers, which Ray places on any machine of the cluster.  Everything else
(D, H, G, the log, checkpoints) stays in the learner's process.

How the batch is split: worker ``w`` holds one ``WritingEnv(writer="arm")`` of ``R * N / W``
numerals, ``N / W`` of every run, so each worker's policy is the whole stacked G (its weights
are sent by TorchRL's Ray weight sync before every iteration) and the rows come back as
``[W, R, N / W]`` -> ``[R, N]``: sample ``n`` of run ``r`` was written by worker ``n // (N / W)``.

Determinism: before every iteration the learner seeds each worker (``set_seed`` of
:class:`SeededCollector` seeds the env's noise ``z``, the arm's jitter and the worker's torch
generator, which draws the policy's sample ``xi``), and every batch starts with a reset
(``reset_at_each_iter``), so iteration ``i``'s batch is a function of ``(cfg.seed, i, w)`` and
G's weights alone: the same seed and the same number of workers give the same numbers,
wherever Ray places the workers.  The noise streams are not those of the in-process
collector, so a run's numbers depend on ``num_workers`` (one worker is not the in-process run).

Ray is an optional extra (``pip install -e '.[ray]'``); :func:`require_ray` says so clearly.
"""
from __future__ import annotations

import functools
import os
from typing import Sequence

import numpy as np
import torch
from torchrl.collectors import Collector

from hitl.config import HitlConfig
from hitl.policy import make_policy
from hitl.train import Algorithm2
from sim.config import ConfigError
from sim.env import WritingEnv
from sim.seeding import stream_seed

INSTALL_HINT = "pip install -e '.[ray]'"


class RayNotInstalled(ConfigError, ImportError):
    """Ray is needed (``--ray``, ``RayArmAlgorithm2``) but not installed."""


def require_ray():
    """The ``ray`` module, or :class:`RayNotInstalled` with the command that installs it."""
    try:
        import ray
    except ImportError:
        raise RayNotInstalled(f"Ray is not installed; install the optional extra with: {INSTALL_HINT}") from None
    return ray


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def connect(address: str) -> bool:
    """Join the Ray cluster at ``address`` (``"auto"``, ``"host:port"``, ``"ray://host:10001"``) or,
    for ``"local"``, start a local cluster with one CPU per available core.  A process already
    connected to Ray keeps its connection.  Returns whether this call connected (then the
    caller disconnects with ``ray.shutdown()`` when done)."""
    ray = require_ray()
    if ray.is_initialized():
        return False
    if not address:
        raise ConfigError("a Ray address is needed: 'local' or the cluster's address (e.g. 'auto', 'host:6379')")
    if address == "local":
        ray.init(address="local", num_cpus=available_cores(), include_dashboard=False)
    else:
        ray.init(address=address)
    return True


class SeededCollector(Collector):
    """A :class:`~torchrl.collectors.Collector` whose ``set_seed`` also seeds the process's torch
    generator, which draws the policy's samples: seeded before each batch (and reset at each
    batch), a remote worker's batch depends on its seed alone."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        torch.manual_seed(stream_seed(seed, "xi"))
        return super().set_seed(seed, static_seed)

    def __repr__(self):  # Ray prints an actor's repr when it starts: keep it to one line
        return f"{type(self).__name__}(pid={os.getpid()})"


def _worker_layout(numerals: Sequence[int], N: int, num_workers: int) -> int:
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1; got {num_workers}")
    if N % num_workers:
        raise ValueError(f"N={N} numerals per run cannot be split evenly over {num_workers} workers")
    if not len(numerals):
        raise ValueError("no runs")
    return N // num_workers


def worker_env_factory(numerals: Sequence[int], N: int, cfg: HitlConfig, num_workers: int,
                       writer_kwargs: dict | None = None):
    """A picklable factory of one worker's env: ``N / W`` numerals of each run, run-major."""
    per = _worker_layout(numerals, N, num_workers)
    return functools.partial(WritingEnv, writer=cfg.writer, batch_size=len(numerals) * per, n_points=cfg.N_p,
                             z_dim=cfg.z_dim, numerals=np.repeat(np.asarray(numerals, np.int64), per).tolist(),
                             writer_kwargs=dict(writer_kwargs or {}))


def ray_arm_collector(policy, numerals: Sequence[int], N: int, cfg: HitlConfig, *, num_workers: int = 2,
                      iterations: int | None = None, writer_kwargs: dict | None = None):
    """A synchronous :class:`~torchrl.collectors.distributed.RayCollector` of ``num_workers``
    arm workers (one CPU each) writing ``N`` numerals of each run in ``numerals`` per batch.

    ``policy`` maps a worker's batch (``z [R * N / W, z_dim]``) to actions (see
    :func:`hitl.policy.make_policy` with ``runs=len(numerals)``); ``iterations``: batches to
    collect (default ``cfg.T``).  Ray must be connected (:func:`connect`).  Batches come back
    stacked ``[W, R * N / W, 1]``; :func:`to_runs` puts them in ``[R, N]`` order."""
    require_ray()
    from torchrl.collectors.distributed import RayCollector

    R = len(numerals)
    env_fn = worker_env_factory(numerals, N, cfg, num_workers, writer_kwargs)
    iterations = cfg.T if iterations is None else int(iterations)
    return RayCollector([env_fn] * num_workers, policy, frames_per_batch=R * N, total_frames=R * N * iterations,
                        sync=True, reset_at_each_iter=True, collector_class=SeededCollector,
                        collector_kwargs={"auto_register_policy_transforms": False},
                        remote_configs={"num_cpus": 1})


def to_runs(td, R: int, N: int):
    """A synchronous batch ``[W, R * N / W, 1]`` -> ``[R, N]`` (row ``n`` from worker ``n // (N / W)``)."""
    W = td.shape[0]
    return td.reshape(W, R, N // W).permute(1, 0, 2).reshape(R, N)


def seed_workers(collector, seed: int, i: int) -> None:
    """Seed every worker for iteration ``i`` (in parallel; returns when all are seeded)."""
    import ray

    ray.get([c.set_seed.remote(stream_seed(seed, i, "ray-worker", w), True)
             for w, c in enumerate(collector.remote_collectors)])


class RayArmAlgorithm2(Algorithm2):
    """:class:`~hitl.train.Algorithm2` whose collection runs on ``num_workers`` Ray arm workers.

    Same arguments as ``Algorithm2`` (``cfg.writer`` must be ``"arm"``) plus ``address``
    (see :func:`connect`; a process already connected to Ray keeps its connection) and
    ``num_workers`` (which must divide ``cfg.N``).  The learner keeps an in-process arm for
    :meth:`sample`.  Call :meth:`close` to stop the workers."""

    def __init__(self, specs, sources=None, cfg: HitlConfig | None = None, data=None, log=None, out_dir=None,
                 progress: bool = False, writer_kwargs: dict | None = None, *, address: str = "local",
                 num_workers: int = 2, reward_model=None,
                 preference_model=None):
        cfg = cfg or HitlConfig(writer="arm")
        if cfg.writer != "arm":
            raise ValueError(f"RayArmAlgorithm2 collects with arm workers; cfg.writer is {cfg.writer!r}")
        self.num_workers = int(num_workers)
        self._numerals = [s.numeral for s in specs]
        _worker_layout(self._numerals, cfg.N, self.num_workers)
        super().__init__(specs, sources, cfg, data, log, out_dir, progress, writer_kwargs, reward_model,
                         preference_model)
        self._owns_ray = connect(address)
        # the workers' policy: the same G (shared parameters) on a worker's batch of R * N / W
        self.worker_policy = make_policy(self.G, self.R, self.cfg.Sigma)
        self._ray = None
        self._ray_next = None  # the iteration the live collector collects next

    def _collect(self, i: int):
        cfg, R, N = self.cfg, self.R, self.cfg.N
        if self._ray is None or self._ray_next != i:  # first use, or resumed from a checkpoint
            self._stop_workers()
            self._ray = ray_arm_collector(self.worker_policy, self._numerals, N, cfg, num_workers=self.num_workers,
                                          iterations=max(cfg.T - i, 1), writer_kwargs=self._writer_kwargs)
            self._ray_iter = iter(self._ray)
        self._ray.update_policy_weights_(self.worker_policy)  # G after iteration i - 1's update
        seed_workers(self._ray, cfg.seed, i)
        batch = to_runs(next(self._ray_iter), R, N)  # the TensorDict [R, N] of hitl.train's keys
        self._ray_next = i + 1
        return batch

    def _stop_workers(self):
        if self._ray is not None:
            self._ray.shutdown()
            self._ray = None

    def close(self):
        self._stop_workers()
        super().close()
        if self._owns_ray:
            import ray

            ray.shutdown()
            self._owns_ray = False

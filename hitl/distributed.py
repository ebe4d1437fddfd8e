"""Arm collection at scale: arm worker processes feeding Algorithm 2 through TorchRL's collectors.

One pybullet arm writes about a hundred numerals a second on one core (the dynamic arm; about
1,300 kinematic); a stack of a hundred runs needs 6,400 numerals per iteration.
:class:`ArmWorkersAlgorithm2` is :class:`~hitl.train.Algorithm2` with lines 2-3 (collection)
done by ``num_workers`` arm workers: :class:`LocalArmAlgorithm2` runs them on this machine
through a :class:`torchrl.collectors.MultiSyncCollector`, :class:`RayArmAlgorithm2` on any
machine of a Ray cluster through a :class:`torchrl.collectors.distributed.RayCollector`.
Everything else (D, H, G, the log, checkpoints) stays in the learner's process.

How the batch is split: worker ``w`` holds one ``WritingEnv(writer="arm")`` of ``R * N / W``
numerals, ``N / W`` of every run, so each worker's policy is the whole stacked G (its weights
are sent by the collector's weight sync before every iteration) and the rows come back as
``[W, R, N / W]`` -> ``[R, N]``: sample ``n`` of run ``r`` was written by worker ``n // (N / W)``.

Determinism (the Ray workers; the local ones: :class:`LocalArmAlgorithm2`): before every
iteration the learner seeds each worker (``set_seed`` of
:class:`SeededCollector` seeds the env's noise ``z``, the arm's jitter and the worker's torch
generator, which draws the policy's sample ``xi``), and every batch starts with a reset
(``reset_at_each_iter``), so iteration ``i``'s batch is a function of ``(cfg.seed, i, w)`` and
G's weights alone: the same seed and the same number of workers give the same numbers,
wherever Ray places the workers.  The noise streams are not those of the in-process
collector, so a run's numbers depend on ``num_workers`` (one worker is not the in-process run).

Ray is an optional extra (``pip install -e '.[ray]'``); :func:`require_ray` says so clearly.

Trust (:func:`connect`): a Ray cluster runs whatever code a connected client sends it.
``"local"`` starts a cluster of this machine that only this machine can reach: Ray's loopback
mode (node address 127.0.0.1, so every Ray server listens on 127.0.0.1 alone) with Ray's token
authentication, the token a fresh secret in this process's environment (never on disk).  A
cluster address is checked before any work (:func:`check_address`): it must resolve to a
loopback or private-network address (never a public one), something must listen there within
seconds, and it must speak gRPC, as Ray does; the network between the machines must be one
you trust (docs/scaling.md).
"""
from __future__ import annotations

import functools
import ipaddress
import os
import secrets
import socket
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


CONNECT_SECONDS = 5.0  # how long check_address waits for an answer at a cluster's address
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS
_LOCAL_ENV = ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")
_saved_env: dict | None = None  # the environment before a local cluster was started (restored by disconnect)


def _host_port(address: str) -> tuple[str, int]:
    text = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--ray {address!r}: expected 'local', 'auto', HOST:PORT or ray://HOST:PORT")
    return host, int(port)


def check_address(address: str, seconds: float = CONNECT_SECONDS) -> None:
    """Check a cluster address before any work (see module doc): it resolves, to a loopback or
    private-network address, something answers there within ``seconds``, and it speaks gRPC
    (HTTP/2), as Ray's servers do.  Raises :class:`~sim.config.ConfigError` saying which fails."""
    if address == "local":
        return
    if address == "auto":  # the cluster Ray would join: RAY_ADDRESS, or the last `ray start` here
        require_ray()
        from ray._private import services

        try:
            found = services.canonicalize_bootstrap_address(address)
        except (ConnectionError, ValueError):  # Ray says there is none
            found = None
        if not found:
            raise ConfigError("--ray auto: no running Ray cluster found on this machine (start one with "
                              "`ray start --head`, or pass its HOST:PORT)")
        address = found
    host, port = _host_port(address)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ConfigError(f"--ray {address}: cannot resolve {host!r} ({exc.strerror})") from None
    public = [i[4][0] for i in infos if ipaddress.ip_address(i[4][0].split("%")[0]).is_global]
    if public:
        raise ConfigError(f"--ray {address}: {host} is the public address {public[0]}; a Ray cluster runs any code "
                          "sent to it and must sit on a trusted private network (docs/scaling.md)")
    try:
        with socket.create_connection((host, port), timeout=seconds) as conn:
            conn.settimeout(seconds)
            conn.sendall(_HTTP2_PREFACE)
            reply = conn.recv(9)
    except OSError as exc:
        raise ConfigError(f"--ray {address}: no Ray cluster answers there within {seconds:g} s "
                          f"({exc.strerror or type(exc).__name__})") from None
    if len(reply) < 4 or reply[3] != 0x04:  # an HTTP/2 server answers with a SETTINGS frame
        raise ConfigError(f"--ray {address}: something answers there, but not a Ray cluster (no gRPC)")


def _start_local_cluster(ray) -> None:
    """A cluster of this machine, reachable from this machine alone (see module doc)."""
    global _saved_env
    from ray._private import ray_constants
    from ray._private.authentication.authentication_token_setup import _enable_token_auth
    from ray._raylet import AuthenticationTokenLoader

    _saved_env = {k: os.environ.get(k) for k in _LOCAL_ENV}
    # Ray's loopback mode (its default on macOS and Windows): the node's address is 127.0.0.1, and
    # Ray's servers then listen there alone; its processes inherit the setting
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    was, ray_constants.ENABLE_RAY_CLUSTER = ray_constants.ENABLE_RAY_CLUSTER, False
    os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)  # 256 bits, in the environment only
    _enable_token_auth()  # RAY_AUTH_MODE=token, and Ray's config reloaded to see it
    AuthenticationTokenLoader.instance().reset_cache()
    try:
        ray.init(address="local", num_cpus=available_cores(), include_dashboard=False)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = was


def connect(address: str) -> bool:
    """Join the Ray cluster at ``address`` (``"auto"``, ``"host:port"``, ``"ray://host:10001"``,
    checked first by :func:`check_address`) or, for ``"local"``, start a cluster of this
    machine alone with one CPU per available core (see module doc).  A process already
    connected to Ray keeps its connection.  Returns whether this call connected (then the
    caller ends it with :func:`disconnect` when done)."""
    ray = require_ray()
    if ray.is_initialized():
        return False
    if not address:
        raise ConfigError("a Ray address is needed: 'local' or the cluster's address (e.g. 'auto', 'host:6379')")
    if address == "local":
        _start_local_cluster(ray)
        return True
    check_address(address)
    try:
        ray.init(address=address)
    except Exception as exc:  # Ray's refusals come in many types (ConnectionError, AuthenticationError, ...)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"--ray {address}: Ray could not join the cluster ({first})") from None
    return True


def disconnect() -> None:
    """End this process's Ray connection (and the local cluster it started), and give back the
    environment a local cluster changed."""
    global _saved_env
    import ray

    ray.shutdown()
    if _saved_env is not None:
        for k, v in _saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        _saved_env = None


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


class ArmWorkersAlgorithm2(Algorithm2):
    """:class:`~hitl.train.Algorithm2` whose collection (lines 2-3) runs on ``num_workers`` arm
    worker processes, each writing ``N / W`` numerals of every run (``worker_env_factory``),
    their batches put back in ``[R, N]`` order (``to_runs``).  Subclasses say where the workers
    run: :class:`LocalArmAlgorithm2` (TorchRL's ``MultiSyncCollector``, this machine) and
    :class:`RayArmAlgorithm2` (TorchRL's ``RayCollector``, any machine of a Ray cluster).

    Same arguments as ``Algorithm2`` (``cfg.writer`` must be ``"arm"``) plus ``num_workers``
    (which must divide ``cfg.N``).  The learner keeps an in-process arm for :meth:`sample`.
    Call :meth:`close` to stop the workers."""

    def __init__(self, specs, sources=None, cfg: HitlConfig | None = None, data=None, log=None, out_dir=None,
                 progress: bool = False, writer_kwargs: dict | None = None, *, num_workers: int = 2,
                 reward_model=None, preference_model=None):
        cfg = cfg or HitlConfig(writer="arm")
        if cfg.writer != "arm":
            raise ValueError(f"{type(self).__name__} collects with arm workers; cfg.writer is {cfg.writer!r}")
        self.num_workers = int(num_workers)
        self._numerals = [s.numeral for s in specs]
        _worker_layout(self._numerals, cfg.N, self.num_workers)
        super().__init__(specs, sources, cfg, data, log, out_dir, progress, writer_kwargs, reward_model,
                         preference_model)
        # the workers' policy: the same G (shared parameters) on a worker's batch of R * N / W
        self.worker_policy = make_policy(self.G, self.R, self.cfg.Sigma)
        self._workers = None  # the live collector of the workers
        self._workers_next = None  # the iteration it collects next

    def _start_workers(self, iterations: int):
        """A collector of the workers for ``iterations`` batches, and its iterator."""
        raise NotImplementedError

    def _seed_workers(self, i: int) -> None:
        raise NotImplementedError

    def _collect(self, i: int):
        R, N = self.R, self.cfg.N
        if self._workers is None or self._workers_next != i:  # first use, or resumed from a checkpoint
            self._stop_workers()
            self._workers, self._workers_iter = self._start_workers(max(self.cfg.T - i, 1))
        self._workers.update_policy_weights_(self.worker_policy)  # G after iteration i - 1's update
        self._seed_workers(i)
        batch = to_runs(next(self._workers_iter), R, N)  # the TensorDict [R, N] of hitl.train's keys
        self._workers_next = i + 1
        return batch

    def _stop_workers(self):
        if self._workers is not None:
            self._workers.shutdown()
            self._workers = None

    def close(self):
        self._stop_workers()
        super().close()


def local_arm_collector(policy, numerals: Sequence[int], N: int, cfg: HitlConfig, *, num_workers: int = 2,
                        writer_kwargs: dict | None = None):
    """A :class:`~torchrl.collectors.MultiSyncCollector` of ``num_workers`` arm worker processes
    on this machine writing ``N`` numerals of each run in ``numerals`` per batch, stacked
    ``[W, R * N / W, 1]`` as the Ray collector's (``to_runs`` puts them in ``[R, N]`` order).
    Every batch starts with a reset; the policy's weights reach the workers through the
    collector's weight sync (``update_policy_weights_``)."""
    from torchrl.collectors import MultiSyncCollector

    R = len(numerals)
    env_fn = worker_env_factory(numerals, N, cfg, num_workers, writer_kwargs)
    return MultiSyncCollector([env_fn] * num_workers, policy, frames_per_batch=R * N, total_frames=-1,
                              reset_at_each_iter=True, cat_results="stack", collector_class=SeededCollector,
                              auto_register_policy_transforms=False)


class LocalArmAlgorithm2(ArmWorkersAlgorithm2):
    """Algorithm 2 fed by ``num_workers`` arm worker processes on this machine through TorchRL's
    ``MultiSyncCollector`` (no Ray needed).

    Determinism: before every iteration the collector's ``set_seed`` seeds the workers from
    ``(cfg.seed, i)`` (TorchRL gives worker ``w`` the seed its worker ``w - 1`` hands on and
    seeds the worker's torch generator, which draws the policy's sample ``xi``, with it), and
    every batch starts with a reset: iteration ``i``'s batch is a function of ``(cfg.seed, i,
    W)`` and G's weights alone.  Its noise streams are not those of the in-process collector,
    nor the Ray workers'."""

    def _start_workers(self, iterations: int):
        c = local_arm_collector(self.worker_policy, self._numerals, self.cfg.N, self.cfg,
                                num_workers=self.num_workers, writer_kwargs=self._writer_kwargs)
        return c, iter(c)

    def _seed_workers(self, i: int) -> None:
        self._workers.set_seed(stream_seed(self.cfg.seed, i, "local-workers") % 2 ** 32)  # numpy takes 32 bits


class RayArmAlgorithm2(ArmWorkersAlgorithm2):
    """Algorithm 2 fed by ``num_workers`` Ray arm workers (see the module's doc), anywhere in the
    cluster at ``address`` (see :func:`connect`; a process already connected to Ray keeps its
    connection)."""

    def __init__(self, specs, sources=None, cfg: HitlConfig | None = None, data=None, log=None, out_dir=None,
                 progress: bool = False, writer_kwargs: dict | None = None, *, address: str = "local",
                 num_workers: int = 2, reward_model=None, preference_model=None):
        super().__init__(specs, sources, cfg, data, log, out_dir, progress, writer_kwargs, num_workers=num_workers,
                         reward_model=reward_model, preference_model=preference_model)
        self._owns_ray = connect(address)

    def _start_workers(self, iterations: int):
        c = ray_arm_collector(self.worker_policy, self._numerals, self.cfg.N, self.cfg, num_workers=self.num_workers,
                              iterations=iterations, writer_kwargs=self._writer_kwargs)
        return c, iter(c)

    def _seed_workers(self, i: int) -> None:
        seed_workers(self._workers, self.cfg.seed, i)

    def close(self):
        super().close()
        if self._owns_ray:
            disconnect()
            self._owns_ray = False

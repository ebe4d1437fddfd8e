"""The writing world as a TorchRL environment (DESIGN decision 4).

One step is one numeral: the observation holds the generator's noise ``z`` and the target
numeral; the action is the trajectory ``[N_p, 3]``; the step returns the W(.) image, the traced
tip path (``tip_path [M, 3]``, paper units, ``(x, y, e)`` with ``e > 0`` on the board), the
per-waypoint reach flags and an ``empty`` flag.  Episodes last one step.  The
reward entry is zero: rewards come from the current D and H at training time (eq. 12), never
from the environment.  The env is batched (``batch_size=[B]``): a whole batch of numerals is
written in one call to the writer, which is what makes the fast writer fast.

``writer="arm"`` gives each env instance its own pybullet arm (``sim.arm.ArmWriter``, which
cannot be pickled): in multiprocess collectors, pass a factory (e.g.
``functools.partial(WritingEnv, writer="arm")``) so that each worker builds its own.  The
env's seed seeds the noise ``z`` and the writer (``set_seed``, where it has one).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from sim.trajectory import HIGH, LOW, N_P
from sim.writer import Writer
from sim.writers import make_writer

Z_DIM = 10  # G's input noise, paper 000: 10 -> 100 -> 50 -> 3 N_p


class WritingEnv(EnvBase):
    """``z`` and target numeral in, trajectory as action, image out.

    Args:
        writer: ``"fast"``, ``"arm"`` or a :class:`~sim.writer.Writer` instance.
        batch_size: numerals written per step.
        numerals: the target numeral of every row (an int), or one per row (a sequence).
        z_dim: length of the noise vector ``z ~ N(0, I)``.
        writer_kwargs: passed to :func:`~sim.writers.make_writer` when ``writer`` is a name.
    """

    def __init__(self, writer: str | Writer = "fast", batch_size: int | Sequence[int] = 64,
                 numerals: int | Sequence[int] = 0, z_dim: int = Z_DIM, n_points: int = N_P,
                 seed: int | None = None, writer_kwargs: dict | None = None, device="cpu"):
        bs = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(bs) != 1:
            raise ValueError(f"WritingEnv supports a 1-D batch; got batch_size={tuple(bs)}")
        super().__init__(device=device, batch_size=bs)
        self.writer = writer if isinstance(writer, Writer) else make_writer(
            writer, n_points=n_points, **(writer_kwargs or {}))
        self.n_points = n_points
        self.z_dim = z_dim
        nums = np.broadcast_to(np.asarray(numerals, dtype=np.int64), bs).copy()
        if nums.min() < 0 or nums.max() > 9:
            raise ValueError(f"numerals must lie in 0..9; got {sorted(set(nums.tolist()))}")
        self.numerals = torch.as_tensor(nums)
        b = bs[0]
        # the traced path's length M depends on the writer (tracking sub-samples): ask it once
        lifted = np.full((1, n_points, 3), [14.0, 14.0, 0.0], dtype=np.float32)
        self.path_len = int(self.writer.trace(lifted)[0].shape[1])
        self.observation_spec = Composite(
            z=Unbounded(shape=(b, z_dim)),
            numeral=Categorical(10, shape=(b,), dtype=torch.int64),
            image=Bounded(0.0, 1.0, shape=(b, 1, 28, 28)),
            tip_path=Unbounded(shape=(b, self.path_len, 3)),
            reached=Categorical(2, shape=(b, n_points), dtype=torch.bool),
            empty=Categorical(2, shape=(b,), dtype=torch.bool),
            shape=bs,
        )
        low = torch.as_tensor(LOW).expand(b, n_points, 3).clone()
        high = torch.as_tensor(HIGH).expand(b, n_points, 3).clone()
        self.action_spec = Bounded(low, high, shape=(b, n_points, 3))
        self.reward_spec = Unbounded(shape=(b, 1))
        self.done_spec = Composite(
            done=Categorical(2, shape=(b, 1), dtype=torch.bool),
            terminated=Categorical(2, shape=(b, 1), dtype=torch.bool),
            truncated=Categorical(2, shape=(b, 1), dtype=torch.bool),
            shape=bs,
        )
        self._gen = torch.Generator()
        self._set_seed(seed if seed is not None else 0)

    def _set_seed(self, seed: int | None):
        seed = int(seed) if seed is not None else 0
        self._gen.manual_seed(seed)
        if hasattr(self.writer, "set_seed"):  # e.g. the arm's servo jitter
            self.writer.set_seed(seed)

    def _blank(self):
        b = self.batch_size[0]
        return dict(image=torch.zeros(b, 1, 28, 28), tip_path=torch.zeros(b, self.path_len, 3),
                    reached=torch.ones(b, self.n_points, dtype=torch.bool), empty=torch.ones(b, dtype=torch.bool))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b = self.batch_size[0]
        z = torch.randn(b, self.z_dim, generator=self._gen)
        done = torch.zeros(b, 1, dtype=torch.bool)
        return TensorDict(dict(z=z, numeral=self.numerals.clone(), done=done, terminated=done.clone(),
                               truncated=done.clone(), **self._blank()), batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        result = self.writer.write(tensordict["action"])
        b = self.batch_size[0]
        # the episode is over (done, terminated): the next observation repeats this one's noise
        # and targets (no draw here, so the noise of the next episode comes from the reset alone)
        done = torch.ones(b, 1, dtype=torch.bool)
        return TensorDict(dict(z=tensordict["z"].clone(), numeral=tensordict["numeral"].clone(),
                               image=torch.from_numpy(result.images), tip_path=torch.from_numpy(result.tip_paths),
                               reached=torch.from_numpy(result.reached), empty=torch.from_numpy(result.empty),
                               reward=torch.zeros(b, 1), done=done, terminated=done.clone(),
                               truncated=torch.zeros_like(done)), batch_size=self.batch_size)

    def close(self, *args, **kwargs):
        self.writer.close()
        return super().close(*args, **kwargs)

"""Writing trajectories: the action of the writing world (paper 000, section III-A and III-D).

A numeral is ``N_p`` points ``(x, y, p)`` (eq. 4): ``x, y`` in ``[0, 28]`` paper units (the
28x28 image frame: x to the right, y downwards, as in MNIST) and brush pressure ``p`` in
``[0, 5]``.  Pressure 0 lifts the pen: the pen travels to that point in the air.

Bounding choice (DESIGN decision 1): raw policy samples are *clipped* to the bounds by the
writer; the policy's log-probability is the Gaussian density of the raw (unclipped) sample.
Clipping is then part of the environment's dynamics, as in Stable-Baselines3's continuous
actions, and the REINFORCE estimator of eq. 10 stays unbiased for the clipped world.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_P = 6  # number of trajectory points, paper 000 section IV-A
XY_MAX = 28.0  # p_x, p_y in [0, 28] (eq. 4)
P_MAX = 5.0  # p_z in [0, 5] (eq. 4)
LOW = np.array([0.0, 0.0, 0.0], dtype=np.float32)
HIGH = np.array([XY_MAX, XY_MAX, P_MAX], dtype=np.float32)


class TrajectoryError(ValueError):
    """A trajectory batch that no writer can accept (wrong shape, NaN, infinity)."""


def as_batch(xi, n_points: int | None = None) -> np.ndarray:
    """Validate a trajectory batch and return it as a float32 array ``[B, N_p, 3]``.

    Accepts numpy arrays, torch tensors and nested lists.  A single trajectory ``[N_p, 3]``
    is promoted to a batch of one.  Raises :class:`TrajectoryError` naming what is wrong.
    """
    if hasattr(xi, "detach"):  # torch tensor, without importing torch here
        xi = xi.detach().cpu().numpy()
    try:
        arr = np.asarray(xi, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"trajectory is not numeric: {exc}") from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise TrajectoryError(
            f"trajectory must have shape [B, N_p, 3] (x, y, pressure); got {tuple(arr.shape)}"
        )
    if arr.shape[1] < 1:
        raise TrajectoryError("trajectory has no points (N_p = 0)")
    if n_points is not None and arr.shape[1] != n_points:
        raise TrajectoryError(f"trajectory has N_p = {arr.shape[1]} points; this writer expects {n_points}")
    bad = ~np.isfinite(arr)
    if bad.any():
        b, i, c = np.argwhere(bad)[0]
        raise TrajectoryError(
            f"trajectory has {int(bad.sum())} non-finite value(s); first at batch {b}, point {i}, "
            f"coordinate {'xyp'[c]} = {arr[b, i, c]}"
        )
    return np.ascontiguousarray(arr)


def clip_to_bounds(xi: np.ndarray) -> np.ndarray:
    """Clip ``x, y`` to ``[0, 28]`` and ``p`` to ``[0, 5]`` (the bounds of eq. 4)."""
    return np.clip(xi, LOW, HIGH).astype(np.float32, copy=False)


def pen_down(xi: np.ndarray) -> np.ndarray:
    """Boolean mask ``[B, N_p]``: the brush touches the board at this point (p > 0)."""
    return xi[..., 2] > 0.0


@dataclass(frozen=True)
class BoardMapping:
    """Eq. 8: paper units to the robot's board frame, ``p^gamma = p_S + gamma * p``.

    ``x_S, y_S, z_S`` (metres) place the numeral's origin on the board; ``gamma`` (metres per
    paper unit) sets its size.  The board frame's z axis points *into* the board from the
    height at which the brush first touches it, so ``z_S + gamma * p_z`` is the commanded
    press depth of the brush (a pressure of 5 with the default gamma presses 10 mm).
    """

    x_S: float = 0.0
    y_S: float = 0.0
    z_S: float = 0.0
    gamma: float = 0.002  # 28 paper units -> 56 mm on the board

    def __post_init__(self):
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise ValueError(f"BoardMapping.gamma must be a positive finite scale; got {self.gamma}")

    def to_board(self, xi) -> np.ndarray:
        """Eq. 8 applied to ``[..., 3]`` points: returns board coordinates (metres)."""
        xi = np.asarray(xi, dtype=np.float64)
        origin = np.array([self.x_S, self.y_S, self.z_S])
        return origin + self.gamma * xi

    def to_paper(self, q) -> np.ndarray:
        """Inverse of eq. 8."""
        q = np.asarray(q, dtype=np.float64)
        origin = np.array([self.x_S, self.y_S, self.z_S])
        return (q - origin) / self.gamma

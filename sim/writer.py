"""The writer interface: a batch of trajectories in, a batch of 28x28 images and traced tip
paths out (DESIGN decision 2).

``Writer`` is the template every backend follows: it validates and clips the trajectory (eq. 4
bounds), traces the pen tip (``trace``: the backend's job), deposits ink along the traced path
with the shared :class:`~sim.brush.BrushModel`, captures the board and applies the shared camera
pipeline W(.) (:class:`~sim.camera.Camera`).  ``WriteResult`` is what ``write`` returns.  The
backends: ``fast`` in ``sim.fast_writer``, ``arm`` in ``sim.arm``; ``sim.writers`` makes either
by name.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.brush import BrushModel
from sim.camera import Camera, ink_to_capture
from sim.trajectory import N_P, as_batch, clip_to_bounds


@dataclass
class WriteResult:
    images: np.ndarray  # [B, 1, 28, 28] float32 in [0, 1], white ink on black (W output)
    tip_paths: np.ndarray  # [B, M, 3] traced tip (x, y, e) in paper units; e > 0 on the board
    reached: np.ndarray  # [B, N_p] bool: waypoint reached without clamping to the workspace
    empty: np.ndarray  # [B] bool: no ink on the board (image all zeros)
    captures: np.ndarray | None = None  # [B, H, W] camera captures before W (if kept)


class Writer:
    """Template of every writer: ``write = W(capture(ink(trace(clip(xi)))))``."""

    name = "writer"

    def __init__(self, brush: BrushModel | None = None, camera: Camera | None = None,
                 n_points: int = N_P, keep_captures: bool = False):
        self.brush = brush or BrushModel()
        self.camera = camera or Camera()
        self.n_points = n_points
        self.keep_captures = keep_captures

    def trace(self, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clipped trajectories ``[B, N_p, 3]`` -> (tip paths ``[B, M, 3]``, reached ``[B, N_p]``)."""
        raise NotImplementedError

    def capture(self, tip_paths: np.ndarray) -> np.ndarray:
        """Tip paths -> camera captures ``[B, H, W]`` (1 = white board)."""
        return ink_to_capture(self.brush.render(tip_paths))

    def images(self, tip_paths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Tip paths -> (W images, empty mask, captures or None)."""
        caps = self.capture(tip_paths)
        images, empty = self.camera(caps)
        return images, empty, caps if self.keep_captures else None

    def write(self, xi) -> WriteResult:
        xi = clip_to_bounds(as_batch(xi, self.n_points))
        paths, reached = self.trace(xi)
        images, empty, caps = self.images(paths)
        return WriteResult(images, paths, reached, empty, caps)

    def close(self):
        pass

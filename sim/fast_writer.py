"""The fast writer: batched and vectorised, no physics (DESIGN decision 2, the ``fast`` backend).

``FastWriter`` traces the commanded polyline through a ``TrackingModel`` (a first-order lag
standing in for the arm's servos) and inks, captures and applies W(.) per numeral in one fused
numba kernel, identical to the unfused ``Writer`` path.  ``ARM_CALIBRATED`` is the tracking
fitted to the writer4 arm by ``sim.calibration.calibrate``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from sim.brush import BrushModel, render_path
from sim.camera import Camera, w_core
from sim.trajectory import N_P
from sim.writer import Writer


@dataclass(frozen=True)
class TrackingModel:
    """How the pen tip follows the commanded waypoints (the fast writer's model of the arm).

    The commanded path is the polyline through the waypoints, sampled ``substeps`` times per
    segment; the tip follows it through a first-order lag per sample,
    ``q_k = q_{k-1} + (1 - lag) * (target_k - q_{k-1})``, which rounds corners the way a
    position-controlled arm does; the brush's press (effective pressure) lags with
    ``pressure_lag``.  ``lag = pressure_lag = 0`` traces the polyline exactly.  The defaults
    are overwritten by the calibration against the arm (``sim.calibration.calibrate``).
    """

    substeps: int = 8
    lag: float = 0.0
    pressure_lag: float = 0.0

    def __post_init__(self):
        if self.substeps < 1:
            raise ValueError(f"TrackingModel.substeps must be >= 1; got {self.substeps}")
        for name in ("lag", "pressure_lag"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"TrackingModel.{name} must lie in [0, 1); got {getattr(self, name)}")

    @property
    def exact(self) -> bool:
        return self.lag == 0.0 and self.pressure_lag == 0.0

    def follow(self, waypoints: np.ndarray) -> np.ndarray:
        """Waypoints ``[B, N, 3]`` of (x, y, e) -> traced path ``[B, M, 3]``."""
        if self.exact:
            return waypoints
        b, n, _ = waypoints.shape
        s = self.substeps
        t = (np.arange(s, dtype=np.float32) + 1.0) / s  # samples along each segment
        a = waypoints[:, :-1, None, :]
        d = (waypoints[:, 1:] - waypoints[:, :-1])[:, :, None, :]
        targets = (a + t[None, None, :, None] * d).reshape(b, (n - 1) * s, 3)
        gain = np.array([1 - self.lag, 1 - self.lag, 1 - self.pressure_lag], dtype=np.float32)
        out = np.empty((b, (n - 1) * s + 1, 3), dtype=np.float32)
        q = waypoints[:, 0].copy()
        out[:, 0] = q
        for k in range(targets.shape[1]):  # a loop over time, vectorised over the batch
            q += gain * (targets[:, k] - q)
            out[:, k + 1] = q
        return out


# The arm's tracking as seen at the waypoints, fitted by ``sim.calibration.calibrate`` against the
# writer4 arm (200 random trajectories, seed 0): lag (1 - 0.9)^2-like per waypoint.  IoU after
# W(.) against the arm: 0.9895 for the exact polyline, 0.9953 with this model; the full
# 6-substep model (0.9991) costs 45% of the fast writer's speed.
ARM_CALIBRATED = TrackingModel(substeps=1, lag=0.0017, pressure_lag=0.0017)


class FastWriter(Writer):
    """Vectorised writer: no physics, the arm's tracking replaced by a calibrated model."""

    name = "fast"

    def __init__(self, brush: BrushModel | None = None, camera: Camera | None = None,
                 tracking: TrackingModel | None = None, n_points: int = N_P,
                 keep_captures: bool = False):
        super().__init__(brush, camera, n_points, keep_captures)
        self.tracking = tracking or ARM_CALIBRATED

    def trace(self, xi):
        waypoints = xi.copy()
        waypoints[..., 2] = self.brush.effective_pressure(xi[..., 2])
        paths = self.tracking.follow(waypoints)
        return paths, np.ones(xi.shape[:2], dtype=np.bool_)

    def images(self, tip_paths):
        if self.keep_captures:
            return super().images(tip_paths)
        # fused: ink, capture and W(.) per numeral in one reused board buffer (the ideal
        # camera's inversion and W's inversion cancel); identical to the unfused path
        b = self.brush
        out = np.zeros((tip_paths.shape[0], 1, self.camera.size, self.camera.size), np.float32)
        empty = np.zeros(tip_paths.shape[0], dtype=np.bool_)
        _write_fused(np.ascontiguousarray(tip_paths, dtype=np.float32), out, empty, b.r0, b.r1,
                     b.px_per_unit, b.margin, b.board_px, *self.camera.params)
        return out, empty, None


@numba.njit(cache=True, nogil=True)
def _write_fused(paths, out, empty, r0, r1, s, margin, board_px, threshold, floor, box, com_target):
    ink = np.zeros((board_px, board_px), dtype=np.float32)
    touched = np.empty(4, dtype=np.int64)
    for b in range(paths.shape[0]):
        touched[0] = board_px
        touched[1] = -1
        touched[2] = board_px
        touched[3] = -1
        render_path(paths[b], ink, r0, r1, s, margin, touched)
        if not w_core(ink, out[b, 0], threshold, floor, box, com_target,
                      touched[0], touched[1], touched[2], touched[3]):
            empty[b] = True
        ink[touched[0]:touched[1] + 1, touched[2]:touched[3] + 1] = 0.0  # clean for the next

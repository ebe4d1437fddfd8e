"""The calibration of the fast writer against the arm (DESIGN decision 2: the fast writer's
tracking behaviour is calibrated from the arm).

``calibrate(writer)`` fits the fast writer's ``TrackingModel`` to an ``ArmWriter``'s traced
paths and measures how well each model agrees (``Calibration``).  Its tools serve the tests and
benchmarks that hold the two backends equal: ``random_trajectories`` (random valid trajectories)
and ``image_iou`` (the ink overlap of two W(.) image batches).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.arm import ArmWriter
from sim.brush import BrushModel
from sim.fast_writer import FastWriter, TrackingModel
from sim.robots import straight_lines
from sim.trajectory import N_P, as_batch, clip_to_bounds


def random_trajectories(n: int, seed: int, n_points: int = N_P, lifted: float = 0.15) -> np.ndarray:
    """Random valid trajectories ``[n, N_p, 3]``: points in ``[2, 26]^2``, pressure in
    ``[0.3, 5]``, a fraction ``lifted`` of the points with pressure 0 (pen up)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(2.0, 26.0, (n, n_points, 2))
    p = rng.uniform(0.3, 5.0, (n, n_points, 1))
    p[rng.random((n, n_points, 1)) < lifted] = 0.0
    return np.concatenate([xy, p], axis=-1).astype(np.float32)


def image_iou(a: np.ndarray, b: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """Per-image IoU ``[B]`` of the ink (pixels above ``threshold``) of two W(.) image batches;
    1 where both are empty."""
    ia, ib = a > threshold, b > threshold
    axes = tuple(range(1, a.ndim))
    union = (ia | ib).sum(axes)
    return np.where(union > 0, (ia & ib).sum(axes) / np.maximum(union, 1), 1.0)


@dataclass(frozen=True)
class Calibration:
    """The fast writer fitted to an arm (``calibrate``), and how well each model agrees.

    ``tracking`` samples the commanded path at the arm's own sub-target rate and lags like its
    servos; ``cheap`` is its equivalent at one sample per segment (the fast writer's cost of the
    exact polyline: the lag then shortens each segment and the press, without rounding corners).
    ``pressure_gain``/``pressure_offset``: the arm's press against ``tracking``'s
    (``e_arm = gain * e + offset`` on the board); ``brush()`` folds them into the brush's radius
    law.  ``rms`` (tip path: board position in paper units, pressure) and ``iou`` (mean image
    IoU after W(.) against the arm) for ``"exact"`` (the polyline), ``"tracking"`` and ``"cheap"``.
    For the dynamic arm (``calibrate_dynamic``) ``rms`` and ``residual_mm`` are the fit's
    residuals on the brush's contact samples (paper units, mm): the ink's position against the
    model's at the same phase of the trajectory, and the bristles' deflection against the
    model's press through ``gain`` and ``offset``; ``iou`` is the fast writer's with the model
    and the calibrated brush (``"exact"``: the default fast writer, uncalibrated).
    """

    tracking: TrackingModel
    cheap: TrackingModel
    pressure_gain: float
    pressure_offset: float
    rms: dict
    iou: dict
    n: int
    residual_mm: dict | None = None  # the dynamic arm's fit residuals in mm (position, press)

    def brush(self, brush: BrushModel | None = None) -> BrushModel:
        """The brush whose width at commanded pressure ``e`` is the arm's at its press:
        ``r0 + r1 (gain e + offset)``."""
        b = brush or BrushModel()
        return BrushModel(r0=b.r0 + b.r1 * self.pressure_offset, r1=b.r1 * self.pressure_gain,
                          lift=b.lift, px_per_unit=b.px_per_unit, margin=b.margin)


def calibrate(writer: ArmWriter, n: int = 200, seed: int = 0, xi: np.ndarray | None = None) -> Calibration:
    """The fast writer fitted to ``writer``: ``calibrate_dynamic`` for the dynamic arm, else (the
    kinematic arm) ``calibrate_kinematic``."""
    if writer.mode == "dynamic":
        return calibrate_dynamic(writer, n, seed, xi)
    return calibrate_kinematic(writer, n, seed, xi)


def _at_phase(paths: np.ndarray, substeps: int, phase: np.ndarray) -> np.ndarray:
    """A path sampled ``substeps`` times per segment ``[B, 1 + (N-1) s, 3]``, linearly
    interpolated at phases ``[B, M]`` (``i + t``: fraction ``t`` of segment ``i``) -> ``[B, M, 3]``."""
    pos = phase * substeps
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, paths.shape[1] - 2) if paths.shape[1] > 1 else 0 * pos.astype(int)
    if paths.shape[1] == 1:
        return np.repeat(paths, phase.shape[1], axis=1)
    w = (pos - i0)[..., None]
    a = np.take_along_axis(paths, i0[..., None], axis=1)
    b = np.take_along_axis(paths, i0[..., None] + 1, axis=1)
    return a * (1 - w) + b * w


def calibrate_dynamic(writer: ArmWriter, n: int = 200, seed: int = 0, xi: np.ndarray | None = None,
                      substeps: int = 8) -> Calibration:
    """Fit the fast writer's ``TrackingModel`` and the brush's pressure law to the dynamic arm
    (``ArmWriter.run``) on ``n`` random valid trajectories (or ``xi``): ``lag`` by least squares
    on the ink's board position against the model's at the same phase of the trajectory (the
    brush's contact samples), ``pressure_lag`` with ``e_arm = gain * e_model + offset`` on the
    bristles' deflection; once at ``substeps`` samples per segment (``tracking``) and once at one
    (``cheap``).  Residuals in mm (``residual_mm``)."""
    from scipy.optimize import minimize_scalar

    xi = random_trajectories(n, seed, writer.n_points) if xi is None else clip_to_bounds(as_batch(xi, writer.n_points))
    trace = writer.run(xi)
    written = np.arange(trace.ink.shape[1])[None, :] < trace.ticks[:, None]
    touch = trace.contact & written
    arm = trace.ink.astype(np.float64)
    mm = writer.mapping.gamma * 1e3

    def model(s, lag, plag):
        p, _ = FastWriter(brush=writer.brush, camera=writer.camera, tracking=TrackingModel(s, lag, plag),
                          n_points=writer.n_points).trace(xi)
        return _at_phase(p.astype(np.float64), s if (lag or plag) else 1, trace.phase)

    def position_rms(m):
        return float(np.sqrt(((m[..., :2] - arm[..., :2]) ** 2).sum(-1)[touch].mean()))

    def press_fit(m):
        both = touch & (m[..., 2] > 0)
        gain, offset = np.polyfit(m[..., 2][both], arm[..., 2][both], 1)
        res = arm[..., 2][both] - (gain * m[..., 2][both] + offset)
        return float(np.sqrt((res ** 2).mean())), float(gain), float(offset)

    def fit(s):
        lag = minimize_scalar(lambda a: position_rms(model(s, a, 0.0)), bounds=(0.0, 0.95), method="bounded",
                              options=dict(xatol=1e-4)).x
        plag = minimize_scalar(lambda a: press_fit(model(s, 0.0, a))[0], bounds=(0.0, 0.95), method="bounded",
                               options=dict(xatol=1e-4)).x
        return TrackingModel(s, round(float(lag), 4), round(float(plag), 4))

    tracking, cheap = fit(substeps), fit(1)
    models = {"exact": TrackingModel(), "tracking": tracking, "cheap": cheap}
    rms, residual, fits = {}, {}, {}
    for k, tm in models.items():
        m = model(tm.substeps, tm.lag, tm.pressure_lag)
        fits[k] = press_fit(m)
        rms[k] = (position_rms(m), fits[k][0])
        residual[k] = (rms[k][0] * mm, rms[k][1] * mm)
    _, gain, offset = fits["tracking"]
    cal = Calibration(tracking=tracking, cheap=cheap, pressure_gain=gain, pressure_offset=offset, rms=rms, iou={},
                      n=len(xi), residual_mm=residual)
    arm_images = writer.images(trace.ink)[0]
    for k, tm in models.items():
        brush = writer.brush if k == "exact" else cal.brush(writer.brush)
        fast = FastWriter(brush=brush, camera=writer.camera, tracking=tm, n_points=writer.n_points)
        cal.iou[k] = float(image_iou(arm_images, fast.write(xi).images).mean())
    return cal


def calibrate_kinematic(writer: ArmWriter, n: int = 200, seed: int = 0, xi: np.ndarray | None = None) -> Calibration:
    """Fit the fast writer's ``TrackingModel`` to the arm's traced paths on ``n`` random valid
    trajectories (or ``xi``): least squares on the tip path, ``lag`` on the board position,
    ``pressure_lag`` on the effective pressure (each a bounded 1-D search), once at the arm's
    sub-target rate and once at one sample per segment."""
    from scipy.optimize import minimize_scalar

    xi = random_trajectories(n, seed, writer.n_points) if xi is None else clip_to_bounds(as_batch(xi, writer.n_points))
    arm_paths, _ = writer.trace(xi)
    s = writer.substeps
    at_waypoints = arm_paths[:, ::s]

    def fast(tm):
        return FastWriter(brush=writer.brush, camera=writer.camera, tracking=tm, n_points=writer.n_points)

    def paths(substeps, lag, pressure_lag):
        p, _ = fast(TrackingModel(substeps, lag, pressure_lag)).trace(xi)
        return p

    def rms(p, ref, cols):
        return float(np.sqrt(((p[..., cols] - ref[..., cols]) ** 2).sum(-1).mean()))

    def fit(substeps, ref, digits):
        lag = minimize_scalar(lambda a: rms(paths(substeps, a, 0.0), ref, [0, 1]), bounds=(0.0, 0.95),
                              method="bounded", options=dict(xatol=1e-5)).x
        plag = minimize_scalar(lambda a: rms(paths(substeps, 0.0, a), ref, [2]), bounds=(0.0, 0.95),
                               method="bounded", options=dict(xatol=1e-5)).x
        return TrackingModel(substeps, round(float(lag), digits), round(float(plag), digits))

    tracking = fit(s, arm_paths, 3)
    cheap = fit(1, at_waypoints, 4)
    model_paths = paths(s, tracking.lag, tracking.pressure_lag)
    exact_paths = straight_lines(paths(1, 0.0, 0.0).astype(np.float64), s)  # polyline, arm's samples
    pressed = (model_paths[..., 2] > 0) & (arm_paths[..., 2] > 0)
    gain, offset = np.polyfit(model_paths[..., 2][pressed], arm_paths[..., 2][pressed], 1)
    arm_images = writer.images(arm_paths)[0]
    models = {"exact": TrackingModel(), "tracking": tracking, "cheap": cheap}
    refs = {"exact": (exact_paths, arm_paths), "tracking": (model_paths, arm_paths),
            "cheap": (paths(1, cheap.lag, cheap.pressure_lag), at_waypoints)}
    return Calibration(
        tracking=tracking, cheap=cheap, pressure_gain=float(gain), pressure_offset=float(offset),
        rms={k: (rms(*refs[k], [0, 1]), rms(*refs[k], [2])) for k in models},
        iou={k: float(image_iou(arm_images, fast(tm).write(xi).images).mean()) for k, tm in models.items()},
        n=len(xi))

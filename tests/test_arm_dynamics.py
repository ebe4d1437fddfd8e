"""The dynamic arm (``sim.dynamics``, ``ArmWriter(mode="dynamic")``): tracking at writing speed,
the brush's contact (no ink in the air, wider when pressed harder, a force exactly while it
inks), the calibration of the fast writer to it, its agreement with the fast writer on random
and on learned writing, determinism."""
from pathlib import Path

import numpy as np
import pytest

from sim.arm import ArmWriter
from sim.calibration import calibrate, image_iou, random_trajectories
from sim.dynamics import ArmDynamics, reference, waypoint_phase
from sim.fast_writer import FastWriter
from tests_support import assert_writes_deterministic_and_batch_free

LEARNED = Path(__file__).parent / "data" / "learned_trajectories.npz"


@pytest.fixture(scope="module")
def arm():
    w = ArmWriter(arm="writer4")
    yield w
    w.close()


def test_dynamics_settings_are_checked_and_named():
    for bad, match in [(dict(speed=0.0), "speed"), (dict(control_rate=10.0), "control_rate"),
                       (dict(bandwidth=40.0), "bandwidth"), (dict(bristle_stiffness=0.0), "bristle_stiffness"),
                       (dict(friction=-0.1), "friction")]:
        with pytest.raises(ValueError, match=match):
            ArmDynamics(**bad)
    w = ArmWriter(arm="three_dof", mode="kinematic")
    try:
        with pytest.raises(ValueError, match="mode='dynamic'"):
            w.run(random_trajectories(1, seed=0))
    finally:
        w.close()


def test_the_reference_walks_each_segment_at_the_writing_speed():
    d = ArmDynamics(speed=50.0, control_rate=240.0, settle=0.0)
    targets = np.array([[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.01, 0.004, 0.0]]])
    ticks = d.segment_ticks(targets)[0]
    np.testing.assert_array_equal(ticks, [48, 20])  # 10 mm and 4 mm at 50/240 mm per tick
    ref = reference(targets[0], ticks, 0)
    assert ref.shape == (1 + 68, 3)
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=-1)  # each segment at most at the speed
    np.testing.assert_allclose(steps[:48], 0.01 / 48, rtol=1e-9)
    np.testing.assert_allclose(steps[48:], 0.004 / 20, rtol=1e-9)
    assert (steps <= d.step_m * (1 + 1e-9)).all()
    phase = waypoint_phase(ticks, 0)
    np.testing.assert_allclose(phase[[0, 48, 68]], [0.0, 1.0, 2.0])


@pytest.mark.parametrize("speed, bound_mm", [(20.0, 0.45), (50.0, 0.6), (100.0, 0.95)])
def test_tracking_error_at_writing_speed_within_its_measured_bound(speed, bound_mm):
    # measured on 30 such trajectories (writer4, 20 Hz servo): RMS on the board 0.27, 0.43,
    # 0.70 mm at 20, 50, 100 mm/s (max 0.56, 0.96, 1.70 mm); the press lags 1.3 mm RMS at any
    # speed (the brush pushes the arm back)
    w = ArmWriter(arm="writer4", dynamics=ArmDynamics(speed=speed))
    try:
        trace = w.run(random_trajectories(12, seed=7))
    finally:
        w.close()
    xy = trace.tracking_error_mm("xy")
    rms = float(np.sqrt((xy ** 2).mean()))
    assert 0.5 * bound_mm < rms < bound_mm, rms
    assert xy.max() < 2.5 * bound_mm
    z = trace.tracking_error_mm("z")
    assert 0.8 < np.sqrt((z ** 2).mean()) < 1.8


def test_tracking_error_grows_with_speed():
    xi = random_trajectories(4, seed=3)
    rms = []
    for v in (20.0, 60.0, 100.0):
        w = ArmWriter(arm="three_dof", dynamics=ArmDynamics(speed=v))
        try:
            e = w.run(xi).tracking_error_mm("xy")
        finally:
            w.close()
        rms.append(np.sqrt((e ** 2).mean()))
    assert rms[0] < rms[1] < rms[2], rms


@pytest.mark.parametrize("name", ["writer4", "three_dof", "kuka"])
def test_no_ink_and_no_force_while_the_pen_is_lifted(name):
    w = ArmWriter(arm=name)
    try:
        xi = random_trajectories(6, seed=2)
        xi[..., 2] = 0.0  # every point lifted
        res = w.write(xi)
        trace = w.last_trace
        assert res.empty.all() and (res.images == 0).all()
        assert not trace.contact.any() and (trace.force == 0).all() and (trace.ink[..., 2] < 0).all()
    finally:
        w.close()


def test_a_wider_line_when_pressed_harder(arm):
    pressures = [0.3, 0.7, 1.5, 2.5, 3.5, 5.0]
    line = np.array([[[6, 14, p], [10, 14, p], [14, 14, p], [18, 14, p], [22, 14, p], [22, 14.5, p]]
                     for p in pressures], np.float32)
    trace = arm.run(line)
    ink = arm.brush.render(trace.ink).sum(axis=(1, 2))  # the line's area on the board
    assert (np.diff(ink) > 0).all(), ink
    deflection = np.array([trace.ink[i, trace.contact[i], 2].mean() for i in range(len(pressures))])
    assert (np.diff(deflection) > 0).all(), deflection
    # the bristles give way: the press is the arm's and the brush's balance, less than commanded
    assert (deflection < np.array(pressures)).all() and (deflection > 0.5 * np.array(pressures)).all()


def test_contact_force_positive_exactly_while_inking_and_a_spring_in_between(arm):
    trace = arm.run(random_trajectories(12, seed=4, lifted=0.3))
    written = np.arange(trace.ink.shape[1])[None, :] < trace.ticks[:, None]
    inking = trace.ink[..., 2] > 0
    np.testing.assert_array_equal(inking, trace.force > 0)
    np.testing.assert_array_equal(inking, trace.contact)
    assert 0.3 < trace.contact[written].mean() < 0.95
    # the bristles' spring: the normal force over the deflection (m) is their stiffness (their
    # damper moves it only while the press changes)
    k = arm.dynamics.bristle_stiffness
    ratio = trace.force[trace.contact] / (trace.ink[..., 2][trace.contact] * arm.mapping.gamma)
    assert abs(np.median(ratio) - k) < 0.05 * k


def test_writes_are_deterministic_and_do_not_depend_on_the_batch(arm):
    a = assert_writes_deterministic_and_batch_free(arm, random_trajectories(5, seed=9), 3)
    assert a.tip_paths.shape == (5, arm.path_len, 3)


def test_calibration_fits_the_dynamic_arm_in_mm_and_improves_agreement(calibration):
    cal = calibration
    # measured (200 trajectories): position residual 0.70 mm for the exact polyline, 0.48 mm for
    # the fitted model; press residual 0.18 mm; the press 0.76 of the command
    pos_exact, _ = cal.residual_mm["exact"]
    pos, press = cal.residual_mm["tracking"]
    assert pos < pos_exact < 1.0 and pos < 0.6 and press < 0.3
    assert 0.6 < cal.pressure_gain < 0.9 and abs(cal.pressure_offset) < 0.1
    assert cal.tracking.lag > 0.0
    assert cal.iou["tracking"] > cal.iou["exact"] + 0.02


@pytest.fixture(scope="module")
def calibration(arm):
    return calibrate(arm, n=40, seed=1)


def _agreement(arm, cal, xi):
    fast = FastWriter(brush=cal.brush(arm.brush), tracking=cal.tracking)
    a, f = arm.write(xi), fast.write(xi)
    return image_iou(a.images, f.images), a, f


def test_dynamic_arm_and_calibrated_fast_writer_agree_on_random_trajectories(arm, calibration):
    iou, a, f = _agreement(arm, calibration, random_trajectories(40, seed=2024))
    assert iou.mean() > 0.8, iou.mean()  # measured 0.87 on 200
    assert (a.empty == f.empty).all()


def test_dynamic_arm_and_calibrated_fast_writer_agree_on_learned_writing(arm, calibration):
    """Trajectories of generators trained by a reduced ten-user study (``LEARNED``: 16 samples of
    each final generator of ``python -m studies.ten_users --users Ada,Gus,Jun --numerals 3,8
    --seeds 0,1 --scale 0.3``, drawn by ``studies.transfer.final_trajectories``), written by both."""
    data = np.load(LEARNED)
    xi = data["xi"][::4]  # 4 of each of the 16 generators
    iou, a, f = _agreement(arm, calibration, xi)
    assert iou.mean() > 0.8, iou.mean()  # measured 0.86 on all 256
    assert (a.empty == f.empty).mean() > 0.95

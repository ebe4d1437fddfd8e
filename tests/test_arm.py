"""The pybullet writing arm: pen on the board, agreement with the fast writer, calibration,
workspace clamping, the camera against pybullet's renderer, determinism."""
import pickle

import numpy as np
import pybullet as pb
import pytest

from sim.arm import ArmWriter
from sim.board import BoardCamera
from sim.calibration import calibrate, image_iou, random_trajectories
from sim.fast_writer import FastWriter
from sim.robots import ARMS
from sim.trajectory import BoardMapping, TrajectoryError
from sim.writers import make_writer
from tests_support import assert_writes_deterministic_and_batch_free


@pytest.fixture(scope="module")
def writers():
    made = {name: ArmWriter(arm=name, mode="kinematic") for name in ARMS}
    yield made
    for w in made.values():
        w.close()


def test_make_writer_builds_the_arm_and_bad_options_are_named():
    w = make_writer("arm", arm="three_dof", n_points=2)
    try:
        assert isinstance(w, ArmWriter) and w.n_points == 2
    finally:
        w.close()
    with pytest.raises(ValueError, match="writer4, three_dof, kuka"):
        ArmWriter(arm="scara")
    with pytest.raises(ValueError, match="position_gain"):
        ArmWriter(position_gain=0.0)
    with pytest.raises(ValueError, match="n_points"):
        ArmWriter(n_points=0)
    with pytest.raises(ValueError, match="dynamic, kinematic"):
        ArmWriter(mode="rigid")


@pytest.mark.parametrize("arm", ARMS)
def test_pen_on_the_board_while_pressed_and_above_it_while_lifted(writers, arm):
    w = writers[arm]
    xi = random_trajectories(40, seed=11, lifted=0.4)
    paths, reached = w.trace(xi)
    assert reached.all()
    s = w.substeps
    depth_mm = paths[..., 2] * w.mapping.gamma * 1e3  # inverse of eq. 8 undone: press in mm
    pressed = xi[..., 2] > 0
    n_down = n_up = 0
    for b in range(len(xi)):
        for i in range(xi.shape[1] - 1):
            seg = depth_mm[b, i * s:(i + 1) * s + 1]
            if pressed[b, i] and pressed[b, i + 1]:
                assert (seg > 0).all(), (b, i, seg)
                n_down += 1
            elif not pressed[b, i] and not pressed[b, i + 1]:
                assert (seg < 0).all(), (b, i, seg)
                np.testing.assert_allclose(seg, -w.brush.lift * w.mapping.gamma * 1e3, atol=0.05)
                n_up += 1
    assert n_down > 50 and n_up > 5
    # at a waypoint the press is the commanded one, p_z^gamma = z_S + gamma p (eq. 8), up to the
    # servo's lag
    ends = paths[:, ::s, 2][pressed]
    np.testing.assert_allclose(ends, xi[..., 2][pressed], atol=0.1)


def test_press_depth_is_pybullets_penetration_of_the_board(writers):
    w = writers["writer4"]
    r = w.robot
    for p in [4.0, 0.5, 0.0]:
        target = w.targets(np.array([[[9.0, 17.0, p]]], np.float32))
        q, _ = r.plan(target, 1)
        r.set_joints(q[0, 0])
        depth = w.press_depth(r.tip_position())
        closest = pb.getClosestPoints(r.body, w.board_id, 0.05, linkIndexA=r.tip, physicsClientId=w.client)
        tip_radius = pb.getCollisionShapeData(r.body, r.tip, physicsClientId=w.client)[0][3][0]
        assert abs(-closest[0][8] - tip_radius - depth) < 1e-6  # contact distance < 0: penetration
        expected = p if p > 0 else -w.brush.lift
        assert abs(depth - expected * w.mapping.gamma) < 1e-6
    r.set_joints(w.home)


@pytest.mark.parametrize("arm", ARMS)
def test_kinematic_arm_and_fast_writer_agree_on_200_random_valid_trajectories(writers, arm):
    xi = random_trajectories(200, seed=2024)
    a = writers[arm].write(xi)
    f = FastWriter().write(xi)
    iou = image_iou(a.images, f.images)
    assert iou.mean() >= 0.85  # the bound
    assert iou.mean() >= 0.95 and np.percentile(iou, 10) >= 0.85  # measured: 0.98-0.99
    assert np.abs(a.images - f.images).mean() < 0.02
    assert (a.empty == f.empty).all()


def test_calibration_recovers_the_servo_lag_and_improves_agreement():
    # a soft servo: 2 physics steps at gain 0.6 per sub-target leave (1 - 0.6)^2 of the error
    soft = ArmWriter(arm="three_dof", mode="kinematic", position_gain=0.6, physics_steps=2)
    try:
        cal = calibrate(soft, n=80, seed=3)
    finally:
        soft.close()
    assert cal.tracking.substeps == soft.substeps
    assert abs(cal.tracking.lag - 0.16) < 0.01 and abs(cal.tracking.pressure_lag - 0.16) < 0.01
    assert abs(cal.pressure_gain - 1.0) < 0.01 and abs(cal.pressure_offset) < 0.01
    assert cal.rms["tracking"][0] < 0.05 < cal.rms["exact"][0]
    assert cal.iou["tracking"] > 0.99 > cal.iou["exact"]
    assert cal.iou["exact"] < cal.iou["cheap"] < cal.iou["tracking"]
    b = cal.brush()
    assert abs(b.r1 - 0.3) < 0.01 and abs(b.r0 - 0.5) < 0.01


def test_kinematic_arm_tracks_stiffly(writers):
    cal = calibrate(writers["writer4"], n=60, seed=5)
    assert abs(cal.tracking.lag - 0.01) < 0.005  # gain 0.9, 2 steps: (1 - 0.9)^2
    assert cal.iou["exact"] > 0.97


# how far each arm's pen tip reaches from its base axis, roughly (m), on the board
REACH = {"writer4": 0.43, "three_dof": 0.32, "kuka": 0.85}


@pytest.mark.parametrize("arm", ARMS)
def test_unreachable_waypoints_are_clamped_and_flagged_never_raised(arm):
    # numerals 0.56 m tall (gamma = 0.02) straddling the edge of the arm's reach
    probe = ArmWriter(arm=arm, mode="kinematic")
    origin_x = probe.board.origin[0]
    probe.close()
    w = ArmWriter(arm=arm, mode="kinematic",
                  mapping=BoardMapping(x_S=-0.25, y_S=origin_x - REACH[arm] - 0.25, gamma=0.02))
    try:
        xi = random_trajectories(12, seed=4)
        res = w.write(xi)
        assert res.images.shape == (12, 1, 28, 28) and np.isfinite(res.images).all()
        assert np.isfinite(res.tip_paths).all()
        assert 0.1 < res.reached.mean() < 0.9
        targets = w.targets(xi)
        beyond = np.hypot(targets[..., 0], targets[..., 1]) > REACH[arm] + 0.05
        assert beyond.any() and not res.reached[beyond].any()
        if arm != "kuka":  # closed form: exactly the kinematics' reach test
            k = w.robot.kinematics
            np.testing.assert_array_equal(res.reached, k.reachable(targets))
            # and the arm stayed in its workspace: every traced tip within the links' span
            tips = w.board.to_world(w.mapping.to_board(res.tip_paths.astype(np.float64)))
            span = np.linalg.norm(tips - [0.0, 0.0, k.l1], axis=-1)
            assert span.max() <= k.l2 + k.l3 + np.hypot(k.l4, k.l5) + 1e-6
        far = ArmWriter(arm=arm, mode="kinematic", mapping=BoardMapping(x_S=-1.5))
        try:
            out = far.write(xi[:3])
            assert not out.reached.any() and np.isfinite(out.images).all()
        finally:
            far.close()
    finally:
        w.close()


def test_writes_are_deterministic_and_do_not_depend_on_the_batch(writers):
    assert_writes_deterministic_and_batch_free(writers["writer4"], random_trajectories(8, seed=9), 5)


def test_servo_jitter_is_seeded():
    def run(seed):
        w = ArmWriter(mode="kinematic", servo_noise=0.002, seed=seed)
        try:
            return w.write(random_trajectories(4, seed=1)).tip_paths
        finally:
            w.close()

    np.testing.assert_array_equal(run(3), run(3))
    d = np.abs(run(3) - run(4)).max()
    assert 0.05 < d < 2.0  # a jitter of 2 mrad moves the tip by a fraction of a paper unit


@pytest.mark.parametrize("n_points", [1, 2, 5])
def test_any_number_of_points(n_points):
    w = ArmWriter(arm="three_dof", mode="kinematic", n_points=n_points)
    try:
        xi = random_trajectories(6, seed=n_points, n_points=n_points, lifted=0.0)
        res = w.write(xi)
        assert res.tip_paths.shape == (6, 1 + (n_points - 1) * w.substeps, 3)
        assert res.reached.shape == (6, n_points) and res.reached.all()
        assert not res.empty.any()
        with pytest.raises(TrajectoryError, match=f"expects {n_points}"):
            w.write(np.ones((1, n_points + 1, 3)))
    finally:
        w.close()


def _markers(w, points):
    """Small red discs lying on the board at paper points ``points``."""
    ids, world = [], []
    for x, y in points:
        q = w.mapping.to_board([x, y, 0.0])
        q[2] = 0.0
        c = w.board.to_world(q)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=0.002, length=0.0002, rgbaColor=[1, 0, 0, 1],
                                   physicsClientId=w.client)
        ids.append(pb.createMultiBody(0, -1, vis, basePosition=list(c + [0, 0, 0.0001]), physicsClientId=w.client))
        world.append(c)
    return ids, np.array(world)


def test_board_camera_matches_pybullets_renderer():
    """Geometry, not photorealism: where board points land in the image.  pybullet's tiny
    renderer samples pixel (i, j) at (i, j + 1) in the pinhole model's coordinates (a half-pixel
    convention of its rasteriser), so its centroids are compared after that shift."""
    w = ArmWriter(arm="writer4", mode="kinematic")
    try:
        pts = [(0, 0), (28, 0), (0, 28), (28, 28), (14, 14), (7, 21), (21, 5)]
        ids, world = _markers(w, pts)
        centre = world[4]
        cams = [BoardCamera.above(w.board, w.brush, w.mapping, resolution=204),  # 4x the default
                BoardCamera(tuple(centre + [0.12, 0.08, 0.30]), tuple(centre), (1.0, 0.0, 0.0), 22.0, 200)]
        for cam in cams:
            w.board_camera = cam
            _, seg = w.render()
            predicted = cam.project(world)
            for bid, p in zip(ids, predicted):
                v, u = np.nonzero(seg == bid)
                assert len(u) > 20
                assert np.hypot(u.mean() - p[0], v.mean() + 1.0 - p[1]) < 0.25
            # ink on the board goes through the writer's capture (the homography) to the same place
            for (x, y), x_world in zip(pts[4:], world[4:]):
                ink = 1.0 - w.capture(np.array([[[x, y, 3.0]]], np.float32))[0]
                vv, uu = np.mgrid[0:ink.shape[0], 0:ink.shape[1]]
                com = np.array([(ink * (uu + 0.5)).sum(), (ink * (vv + 0.5)).sum()]) / ink.sum()
                assert np.linalg.norm(com - cam.project(x_world)) < 0.1
        # the default camera, straight above the numeral at the raster's resolution, is the identity
        default = BoardCamera.above(w.board, w.brush, w.mapping)
        H = default.homography(w.board, w.brush, w.mapping)
        np.testing.assert_allclose(H / H[2, 2], np.eye(3), atol=1e-9)
    finally:
        w.close()


def test_an_oblique_camera_still_gives_mnist_like_images():
    w = ArmWriter(arm="writer4", mode="kinematic")
    centre = w.board_camera.target
    oblique = BoardCamera(tuple(np.add(centre, [0.05, 0.0, 0.35])), centre, (1.0, 0.0, 0.0), 14.0, 96)
    w2 = ArmWriter(arm="writer4", mode="kinematic", board_camera=oblique, keep_captures=True)
    try:
        xi = random_trajectories(30, seed=8, lifted=0.0)
        a, b = w.write(xi), w2.write(xi)
        assert b.captures.shape == (30, 96, 96)
        assert image_iou(a.images, b.images).mean() > 0.6  # a mild perspective only
    finally:
        w.close()
        w2.close()


def test_close_disconnects_and_the_writer_refuses_pickling():
    w = ArmWriter(arm="three_dof", mode="kinematic")
    client = w.client
    with pytest.raises(TypeError, match="worker"):
        pickle.dumps(w)
    w.close()
    assert not pb.getConnectionInfo(client)["isConnected"]
    w.close()  # idempotent
